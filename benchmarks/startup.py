"""Start-up time of the command line: ``--help``, and ``info``/``run`` up to opening the log.

Usage::

    python benchmarks/startup.py [LOG] [--repeats 5]

Each figure is the wall time from just before a child ``python`` is started to the moment
it opens LOG (an ``open`` audit event on the log's path, after which the child exits at
once), so interpreter start-up and every import a command does before reading its log
count, and reading the log does not. ``--help`` is timed to its exit. The median and the
best of ``--repeats`` runs are printed, the commands interleaved; then the ten slowest
imports of ``ratkf run`` up to that moment (``python -X importtime``, cumulative ms).

The children compile to a bytecode cache of their own (``PYTHONPYCACHEPREFIX`` in a
temporary directory, ``PYTHONDONTWRITEBYTECODE`` unset) filled by one untimed round, as
an installed package's ``.pyc`` files are: an environment that writes no bytecode
would time the compilation of every module at every start.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the child: exits with status 77 when it opens the log (argv[1]), then runs the command
_CHILD = """
import os, sys
target = os.path.realpath(sys.argv[1])

def _hook(event, args):
    if event == "open" and isinstance(args[0], (str, bytes, os.PathLike)):
        path = os.path.realpath(os.fsdecode(args[0]))
        if path == target or path.startswith(target + os.sep):
            os._exit(77)

sys.addaudithook(_hook)
from ratkf_cli.cli import main
main(sys.argv[2:], prog_name="ratkf")
"""


def child_env(pycache: Path) -> dict[str, str]:
    """The children's environment: this checkout first, bytecode cached in ``pycache``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONPYCACHEPREFIX": str(pycache)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def time_until_open(log: Path, args: list[str], env: dict[str, str]) -> float:
    """Seconds from starting ``ratkf ARGS`` to its first opening of ``log`` (or its exit)."""
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-c", _CHILD, str(log), *args],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    elapsed = time.perf_counter() - t0
    if res.returncode not in (0, 77):
        raise SystemExit(f"ratkf {' '.join(args)} failed: {res.stderr.strip()}")
    return elapsed


def slowest_imports(
    log: Path, out: Path, env: dict[str, str], count: int = 10
) -> list[tuple[float, str]]:
    """The ``count`` largest cumulative import times (ms) of ``ratkf run LOG`` until open."""
    res = subprocess.run(
        [
            sys.executable,
            "-X",
            "importtime",
            "-c",
            _CHILD,
            str(log),
            "run",
            str(log),
            "-o",
            f"{out}",
        ],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    rows = []
    for line in res.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            _, cumulative, name = line.split("|")
            if cumulative.strip().isdigit() and not name.startswith("  "):
                rows.append((int(cumulative) / 1000, name.strip()))
    return sorted(rows, reverse=True)[:count]


def main() -> None:
    """Print the start-up figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", type=Path, default=ROOT / "sample_logs/corridor.mcap")
    parser.add_argument("--repeats", type=int, default=5)
    opts = parser.parse_args()
    log = opts.log.resolve()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.mcap"
        commands = {
            "--help": ["--help"],
            "info LOG": ["info", str(log)],
            "run LOG": ["run", str(log), "-o", str(out)],
        }
        env = child_env(Path(tmp) / "pycache")
        for args in commands.values():  # untimed: fills the bytecode cache
            time_until_open(log, args, env)
        times: dict[str, list[float]] = {name: [] for name in commands}
        for _ in range(opts.repeats):
            for name, args in commands.items():
                times[name].append(time_until_open(log, args, env))
        print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load {os.getloadavg()}")
        print(f"{'command':<10} {'median s':>9} {'best s':>7}  (to opening LOG; --help to exit)")
        for name, values in times.items():
            print(f"{name:<10} {statistics.median(values):9.3f} {min(values):7.3f}")
        print("\nslowest top-level imports of `ratkf run` before the log is opened (ms):")
        for ms, name in slowest_imports(log, out, env):
            print(f"  {ms:8.1f}  {name}")


if __name__ == "__main__":
    main()
