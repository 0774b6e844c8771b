"""benchmarks/startup.py keeps running (one repeat; the figures themselves are not tested)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_startup_script_times_every_command() -> None:
    res = subprocess.run(
        [sys.executable, "benchmarks/startup.py", "--repeats", "1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    for name in ("--help", "info LOG", "run LOG", "ratkf_cli.pipeline"):
        assert name in res.stdout
