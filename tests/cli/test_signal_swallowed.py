"""A stop raised where Python cannot propagate it is delivered again (issue 23, item 1).

Seen in the stress test: a SIGINT whose handler ran inside importlib's weakref callback
was printed as "Exception ignored in ..." and the run went on to exit 0.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from click.testing import CliRunner

from ratkf_cli.cli import main

ROOT = Path(__file__).resolve().parents[2]

_SCRIPT = """
import signal, sys, time
from ratkf_cli.cli import _RedeliverStops, _Stopped, _raise_stopped
signal.signal(signal.SIGINT, _raise_stopped)
sys.unraisablehook = _RedeliverStops(sys.unraisablehook)

class Finalised:
    def __del__(self):
        signal.raise_signal(signal.SIGINT)  # the handler raises here, inside __del__

try:
    Finalised()
    time.sleep(5)
    print("not stopped")
except _Stopped as err:
    print("stopped", err.signum)
"""


def test_a_stop_inside_a_finalizer_is_raised_again_outside() -> None:
    res = subprocess.run(
        [sys.executable, "-c", _SCRIPT], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert res.stdout.strip() == "stopped 2", res.stderr
    assert "Exception ignored" not in res.stderr


def test_the_hook_is_only_in_place_while_a_command_runs(tmp_path: Path) -> None:
    before = sys.unraisablehook
    result = CliRunner().invoke(main, ["info", str(tmp_path / "missing.mcap")])
    assert result.exit_code == 1
    assert sys.unraisablehook is before
