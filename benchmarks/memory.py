"""Peak RSS of ``ratkf run`` on simulated corridor logs of 1x and 4x the length.

Usage::

    python benchmarks/memory.py [--seconds 14] [--factor 4] [--method rational]...

The corridor scenario allows 7 m of driving (``CorridorScenario``: ``speed * seconds <=
7``), so both logs drive at ``7 / (factor * seconds)`` m/s, the 4x log simply going on
four times as far down the same corridor: the same image rate and motion per image, four
times the images and (about) four times the landmarks. The logs are simulated with the
library (:func:`ratkf_cli.simulate.run.simulate`) into a temporary directory, never kept.

Each ``ratkf run`` (all outputs, input copied) runs in its own child process (``python -m
ratkf_cli run``), so its peak resident set size is the child's own ``ru_maxrss``
(``resource.getrusage(RUSAGE_CHILDREN)`` after waiting for that child alone, read in a
fresh helper process so earlier children do not count).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: run in a fresh interpreter: the child of *this* helper is the only child it waits for
_MEASURE = """
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
proc = subprocess.run(sys.argv[1:], capture_output=True, text=True)
elapsed = time.perf_counter() - t0
usage = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"rc": proc.returncode, "maxrss_kib": usage.ru_maxrss, "s": elapsed,
                  "stdout": proc.stdout[-2000:], "stderr": proc.stderr[-2000:]}))
"""


def make_log(path: Path, seconds: float, speed: float) -> int:
    from ratkf_cli.simulate.run import SimulateConfig, simulate
    from ratkf_cli.simulate.scenario import CorridorScenario

    summary = simulate(
        SimulateConfig(out=path, scenario=CorridorScenario(seconds=seconds, speed_mps=speed))
    )
    return int(getattr(summary, "images", 0) or round(seconds * 10))


def peak_rss(log: Path, out: Path, methods: list[str]) -> dict[str, object]:
    cmd = [sys.executable, "-m", "ratkf_cli", "run", str(log), "-o", str(out), "--force", "--json"]
    for m in methods:
        cmd += ["--method", m]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run(
        [sys.executable, "-c", _MEASURE, *cmd], capture_output=True, text=True, env=env, check=True
    )
    info = json.loads(res.stdout)
    if info["rc"] != 0:
        raise SystemExit(f"ratkf run failed: {info['stderr']}")
    summary = json.loads(info["stdout"][info["stdout"].index("{") :])
    landmarks = sum(int(m["landmarks"]) for m in summary["methods"])
    return {
        "maxrss_mib": info["maxrss_kib"] / 1024,
        "s": info["s"],
        "images": summary["images_processed"],
        "landmarks": landmarks,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=14.0, help="length of the 1x log")
    parser.add_argument("--factor", type=int, default=4)
    parser.add_argument("--method", action="append", default=None)
    args = parser.parse_args()
    methods = args.method or ["rational"]
    speed = 7.0 / (args.factor * args.seconds)
    print(
        f"# {platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d')}, corridor at {speed:.4f} m/s, methods {methods}"
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in (1, args.factor):
            log = Path(tmp) / f"corridor_{k}x.mcap"
            make_log(log, args.seconds * k, speed)
            size = log.stat().st_size / 1e6
            r = peak_rss(log, Path(tmp) / f"out_{k}x.mcap", methods)
            r.update(length=f"{k}x", log_mb=size)
            rows.append(r)
            log.unlink()
    print(f"{'log':<6}{'images':>8}{'landmarks':>11}{'log MB':>9}{'run s':>8}{'peak RSS MiB':>14}")
    for r in rows:
        print(
            f"{r['length']:<6}{r['images']:>8}{r['landmarks']:>11}{r['log_mb']:>9.1f}"
            f"{r['s']:>8.1f}{r['maxrss_mib']:>14.1f}"
        )
    ratio = float(rows[1]["maxrss_mib"]) / float(rows[0]["maxrss_mib"])  # type: ignore[arg-type]
    print(f"# peak RSS {rows[1]['length']} / 1x = {ratio:.3f}")


if __name__ == "__main__":
    main()
