"""Allow ``python -m ratkf_cli``; :func:`entry` is also the ``ratkf`` console script."""

from __future__ import annotations

import os
import signal
from types import FrameType


def _interrupted_early(signum: int, frame: FrameType | None) -> None:
    """SIGINT/SIGTERM outside a command (while importing, or after it returned)."""
    from ratkf_cli import partials

    partials.remove_all()
    os.write(2, f"Error: interrupted ({signal.Signals(signum).name})\n".encode())
    os._exit(128 + signum)


def entry() -> None:
    """Run the command line; a signal that lands before the command's own handlers are in
    place (imports take a few hundred ms) is a quiet exit 130/143, not a traceback."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _interrupted_early)
    from ratkf_cli.cli import main

    main()


if __name__ == "__main__":
    entry()
