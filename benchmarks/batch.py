"""Speed-up of ``ratkf batch`` with 2 workers over 1 (process pool, and Dask LocalCluster).

Usage: python benchmarks/batch.py [--logs N] [--seconds S]

Simulates N corridor logs in a temporary directory, runs ``ratkf batch`` on them with
one worker and with two, and prints the wall times and the ratio. Both runs happen in
this one invocation, so the ratio is comparable even on a noisy machine.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _ratkf(*args: str) -> None:
    subprocess.run(
        [sys.executable, "-m", "ratkf_cli", *args], check=True, stdout=subprocess.DEVNULL
    )


def _timed_batch(logs: list[Path], outdir: Path, *executor: str) -> float:
    started = time.perf_counter()
    _ratkf("batch", *map(str, logs), "-o", str(outdir), "--quiet", "--force", *executor)
    return time.perf_counter() - started


def _burn(n: int) -> int:
    total = 0
    for i in range(n):
        total += i * i
    return total


def _cpu_ceiling(n: int = 20_000_000) -> float:
    """Speed-up of 2 processes over 1 on pure CPU work: what this machine can give at best."""
    import multiprocessing

    started = time.perf_counter()
    _burn(n)
    _burn(n)
    serial = time.perf_counter() - started
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        started = time.perf_counter()
        pool.map(_burn, [n, n])
        parallel = time.perf_counter() - started
    return serial / parallel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=4, help="number of logs (default 4)")
    parser.add_argument("--seconds", type=float, default=6.0, help="seconds per log (default 6)")
    parser.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster runs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        logs = []
        for i in range(args.logs):
            log = root / f"log{i}.mcap"
            _ratkf("simulate", str(log), "--seconds", str(args.seconds), "--seed", str(i))
            logs.append(log)
        print(f"{args.logs} corridor logs of {args.seconds:g} s, {os.cpu_count()} CPUs")
        print(f"machine ceiling: 2 processes of pure CPU work run {_cpu_ceiling():.2f}x one")
        rows = [("process pool", [], ["--workers"])]
        try:
            import distributed  # noqa: F401

            if not args.no_dask:
                rows.append(("dask LocalCluster", ["--scheduler", "local"], ["--workers"]))
        except ImportError:
            print("(Dask distributed not installed: skipping the LocalCluster runs)")
        for label, extra, flag in rows:
            one = _timed_batch(logs, root / "out1", *extra, *flag, "1")
            two = _timed_batch(logs, root / "out2", *extra, *flag, "2")
            print(
                f"{label:18s} 1 worker {one:6.1f} s   2 workers {two:6.1f} s   "
                f"speed-up {one / two:4.2f}x"
            )


if __name__ == "__main__":
    main()
