"""Allow ``python -m ratkf_cli``."""

from ratkf_cli.cli import main

if __name__ == "__main__":
    main()
