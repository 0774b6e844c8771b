"""Ctrl-C and SIGTERM mid-run leave no output and no ``.partial`` file."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupt_removes_the_partial_output(
    sample_log: Path, tmp_path: Path, sig: signal.Signals, code: int
) -> None:
    out = tmp_path / "out.mcap"
    partial = Path(f"{out}.partial")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ratkf_cli",
            "run",
            str(sample_log),
            "-o",
            str(out),
            "--method",
            "ekf",
            "--method",
            "rational",
            "--quiet",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not partial.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert partial.exists(), "the run never started writing"
    time.sleep(0.3)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1].startswith("Error: ")
    assert not out.exists() and not partial.exists()
