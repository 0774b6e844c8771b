"""Seeded fuzzing of ``ratkf info``, ``convert`` and ``run`` with truncated and bit-flipped
logs.

Every case must end with exit status 0 or 1 and no traceback. Used by the CI test (120
cases; 500 with ``RATKF_SLOW_TESTS=1``) and by ``benchmarks/fuzz.py --long`` (20,000 cases).
"""

from __future__ import annotations

import random
import shutil
import tempfile
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from click.testing import CliRunner

from ratkf_cli.cli import main

RUN_FLAGS = [
    "-q",
    "--force",
    "--max-features",
    "30",
    "--no-copy-input",
    "--method",
    "ekf",
    "--method",
    "rational",
]


#: The logs to mutate: (name, ``ratkf simulate --format``), one per container.
SOURCE_FORMATS = (
    ("tiny.mcap", "mcap"),
    ("tiny_db3", "db3"),
    ("tiny.bag", "bag"),
    ("tiny_r2mcap", "rosbag2-mcap"),
)


def simulate_sources(directory: Path) -> list[Path]:
    """One 1-second simulated log per :data:`SOURCE_FORMATS` entry, in ``directory``, and
    a rosbag2-MCAP bag split into two storage files without ``metadata.yaml`` (a killed
    recorder; ``--on-corrupt skip`` merges the files).

    Raises:
        RuntimeError: ``ratkf simulate`` or ``ratkf convert`` failed (its output).
    """
    sources = []
    for name, fmt in SOURCE_FORMATS:
        out = directory / name
        _invoke(["simulate", str(out), "--seconds", "1", "--format", fmt])
        sources.append(out)
    split = directory / "tiny_split"
    split.mkdir()
    whole = str(directory / "tiny_r2mcap")
    _invoke(["convert", whole, str(split / "split_0.mcap"), "--end", "0.5"])
    _invoke(["convert", whole, str(split / "split_1.mcap"), "--start", "0.500000001"])
    sources.append(split)
    return sources


def _invoke(args: list[str]) -> None:
    result = CliRunner().invoke(main, args)
    if result.exit_code != 0:
        raise RuntimeError(result.output)


#: The ways :func:`mutate` damages a log.
MUTATIONS = ("truncate", "flip", "truncate+flip", "zero-block")


@dataclass
class FuzzReport:
    """Counts of a fuzz run: cases per exit status, mutation, source log (name) and
    command, and the failures."""

    cases: int = 0
    exit_codes: Counter[int] = field(default_factory=Counter)
    mutations: Counter[str] = field(default_factory=Counter)
    sources: Counter[str] = field(default_factory=Counter)
    commands: Counter[str] = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)


def mutate(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """Truncate, flip bits, or both (seeded); returns the bytes and the mutation name."""
    out = bytearray(data)
    kind = rng.choice(MUTATIONS)
    if "truncate" in kind:
        out = out[: rng.randrange(len(out))]
    if "flip" in kind and out:
        for _ in range(rng.choice([1, 1, 2, 8, 64])):
            j = rng.randrange(len(out))
            out[j] ^= 1 << rng.randrange(8)
    if kind == "zero-block" and out:
        start = rng.randrange(len(out))
        stop = min(len(out), start + rng.randrange(1, 4096))
        out[start:stop] = bytes(stop - start)
    return bytes(out), kind


def fuzz(
    sources: list[Path], cases: int, seed: int, progress: Callable[[int], None] | None = None
) -> FuzzReport:
    """Run ``cases`` mutated logs through ``info`` (1 in 5), ``convert`` (1 in 5) or ``run``,
    each with ``--on-corrupt skip`` half of the time.

    Args:
        sources: good logs (files, or rosbag2 directories whose storage file is mutated).
        cases: number of cases.
        seed: seed of the case generator.
        progress: called with the case index.
    """
    rng = random.Random(seed)
    report = FuzzReport()
    runner = CliRunner()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for i in range(cases):
            src = rng.choice(sources)
            target = _prepare(src, work)
            victim = _victim(target)
            data, kind = mutate(victim.read_bytes(), rng)
            victim.write_bytes(data)
            command = rng.choice(["info", "convert", "run", "run", "run"])
            args = [command, str(target)]
            if command == "run":
                args += ["-o", str(work / "out.mcap"), *RUN_FLAGS]
            elif command == "convert":
                args += [str(work / "out.mcap"), "--force"]
            if rng.random() < 0.5:
                args += ["--on-corrupt", "skip"]
            result = runner.invoke(main, args)
            report.cases += 1
            report.exit_codes[result.exit_code] += 1
            report.mutations[kind] += 1
            report.sources[src.name] += 1
            report.commands[command] += 1
            escaped = result.exception is not None and not isinstance(result.exception, SystemExit)
            if result.exit_code not in (0, 1) or escaped or "Traceback" in result.output:
                report.failures.append(
                    f"case {i} seed {seed}: {command} {src.name} {kind} {len(data)} bytes -> "
                    f"exit {result.exit_code} {result.exception!r}"
                )
            if (work / "out.mcap.partial").exists():
                report.failures.append(f"case {i}: a .partial file was left behind")
            if progress is not None:
                progress(i)
    return report


def _prepare(src: Path, work: Path) -> Path:
    target = work / src.name
    if target.is_dir():
        shutil.rmtree(target)
    if src.is_dir():
        shutil.copytree(src, target)
    else:
        shutil.copyfile(src, target)
    return target


def _victim(target: Path) -> Path:
    """The file to damage: the log itself, or the largest file of a bag directory."""
    if target.is_file():
        return target
    return max((p for p in target.iterdir() if p.is_file()), key=lambda p: p.stat().st_size)
