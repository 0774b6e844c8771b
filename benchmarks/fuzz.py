"""Fuzz ``ratkf info``, ``convert`` and ``run`` with truncated and bit-flipped logs.

Usage: python benchmarks/fuzz.py [--long] [--cases N] [--seed S]

Default 2,000 cases; ``--long`` runs 20,000. Prints the counts per exit status and per
mutation, and every case that ended otherwise than with exit 0 or 1 and no traceback.
The same generator runs 120 cases in the test suite (tests/faults/test_fuzz.py; 500 with
``RATKF_SLOW_TESTS=1``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from faults.fuzzing import fuzz, simulate_sources  # noqa: E402


def main_() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--long", action="store_true", help="20,000 cases")
    parser.add_argument("--cases", type=int, default=2000, help="number of cases (default 2000)")
    parser.add_argument("--seed", type=int, default=1, help="seed (default 1)")
    args = parser.parse_args()
    cases = 20_000 if args.long else args.cases
    with tempfile.TemporaryDirectory() as tmp:
        sources = simulate_sources(Path(tmp))
        started = time.perf_counter()
        report = fuzz(sources, cases=cases, seed=args.seed)
        elapsed = time.perf_counter() - started
    print(f"{report.cases} cases in {elapsed:.0f} s (seed {args.seed})")
    print("exit codes:", dict(sorted(report.exit_codes.items())))
    print("mutations: ", dict(sorted(report.mutations.items())))
    print(f"failures:   {len(report.failures)}")
    for line in report.failures[:50]:
        print("  ", line)
    return 1 if report.failures else 0


if __name__ == "__main__":
    raise SystemExit(main_())
