"""The benchmark scripts keep running (tiny sizes; the figures themselves are not tested)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str) -> str:
    res = subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=120, check=False
    )
    assert res.returncode == 0, res.stderr
    return res.stdout


def test_filters_script_prints_every_method_and_filterpy() -> None:
    from ratkf_cli.estimation import METHODS

    out = _run("benchmarks/filters.py", "--sizes", "50", "--repeats", "2", "--filterpy-limit", "20")
    assert "filterpy-loop" in out
    for method in METHODS:
        assert f"\n{method} " in out


def test_pipeline_bare_loop_reads_every_image() -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import pipeline as bench
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    images, seconds, _cpu = bench.bare_loop(ROOT / "sample_logs" / "corridor.mcap")
    assert images == 100
    assert seconds > 0
    assert bench.method_sets()[0] == ("rational",)
