"""Start-up (issue 23): ``--help`` imports no command, ``info``/``run`` start without scipy.

scipy alone costs 0.3-1 s to import; the figures are printed by benchmarks/startup.py.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("numpy", "scipy", "cv2", "mcap", "rosbags", "matplotlib", "distributed")


def _modules_after(code: str) -> list[str]:
    """Top-level heavy packages and ratkf command modules imported by ``code``."""
    probe = (
        "import json, sys\n"
        + code
        + "\nprint(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
        + repr(HEAVY)
        + " and '.' not in m or m.startswith('ratkf_cli.cli.'))))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return list(json.loads(out.stdout.splitlines()[-1]))


def test_group_help_imports_no_command_and_no_heavy_package() -> None:
    code = (
        "from ratkf_cli.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass"
    )
    assert _modules_after(code) == []


@pytest.mark.parametrize("name", ["info", "run", "convert", "batch"])
def test_log_commands_start_without_scipy(name: str) -> None:
    """Everything ``info``/``run`` import before opening the log leaves scipy out."""
    code = (
        "import click\nfrom ratkf_cli.cli import main\n"
        f"main.get_command(click.Context(main), {name!r})"
    )
    loaded = _modules_after(code)
    assert "scipy" not in loaded and "matplotlib" not in loaded
    assert f"ratkf_cli.cli.{name}" in loaded


def test_run_library_modules_import_without_scipy() -> None:
    """The pipeline's own imports (geometry, sync, output) take scipy on first use only."""
    loaded = _modules_after("import ratkf_cli.pipeline, ratkf_cli.output.writer")
    assert "scipy" not in loaded
