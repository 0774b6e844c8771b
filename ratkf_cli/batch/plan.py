"""Planning a batch: one job per input log, with unique output names.

Inputs are paths or glob patterns, from the command line or from the ``[[log]]`` entries
of a manifest (:class:`JobEntry`); each becomes a :class:`BatchJob` with the full run
configuration of its entry.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ratkf_cli.config import RunConfig
from ratkf_cli.errors import ConfigError

__all__ = ["BatchJob", "JobEntry", "plan_entries", "plan_jobs"]

_LOG_SUFFIXES = (".mcap", ".bag", ".db3")


@dataclass(frozen=True, slots=True)
class BatchJob:
    """One run of a batch: the full run configuration and whether to redo a finished one.

    Attributes:
        config: the run (input, output and every option).
        problem: why the input cannot be run at all (e.g. a pattern matched nothing),
            or ``None``.
    """

    config: RunConfig
    problem: str | None = None


def _expand(pattern: str) -> list[str]:
    """Paths for one INPUT: itself when it exists, else its glob matches (sorted)."""
    if os.path.exists(pattern):
        return [pattern]
    return sorted(glob.glob(pattern, recursive=True))


def _base_name(path: Path) -> str:
    """The input's name without its log suffix (``run.bag`` gives ``run``)."""
    name = path.name.rstrip("/") or "log"
    for suffix in _LOG_SUFFIXES:
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name


def _output_names(inputs: Sequence[Path]) -> list[str]:
    """Output file names, unique and independent of the order of the inputs.

    ``a/run.bag`` gives ``run.mcap``; when several inputs share a base name, each of them
    is qualified by its parent directory (``a__run.mcap``) and, if that still collides,
    by a hash of its absolute path.
    """
    bases = [_base_name(p) for p in inputs]
    names = []
    for p, base in zip(inputs, bases, strict=True):
        name = base
        if bases.count(base) > 1:
            name = f"{p.resolve().parent.name}__{base}"
        names.append(name)
    final = []
    for p, name in zip(inputs, names, strict=True):
        if names.count(name) > 1:
            digest = hashlib.sha1(str(p.resolve()).encode()).hexdigest()[:8]
            name = f"{name}__{digest}"
        final.append(f"{name}.mcap")
    return final


def plan_jobs(inputs: Sequence[str], outdir: Path, template: RunConfig) -> list[BatchJob]:
    """One job per input log (files, bag directories or glob patterns), same options.

    Args:
        inputs: INPUT arguments; each is a path or a glob pattern (``**`` allowed).
        outdir: directory for the output MCAPs and ``summary.json``.
        template: run options; its input and output paths are replaced per job.

    Returns:
        Jobs in sorted input order; a pattern that matches nothing becomes a job with a
        ``problem`` so it is reported with the others.

    Raises:
        ConfigError: no INPUT at all.
    """
    if not inputs:
        raise ConfigError("batch needs at least one INPUT")
    return plan_entries([JobEntry(tuple(inputs), template)], outdir)


@dataclass(frozen=True, slots=True)
class JobEntry:
    """Inputs that share run options (one ``[[log]]`` of a manifest, or the command line).

    Attributes:
        inputs: paths or glob patterns.
        template: run options; input and output paths are replaced per job.
        label: names the entry in errors (``"fleet.toml [[log]] 2"``), or ``None``.
    """

    inputs: tuple[str, ...]
    template: RunConfig
    label: str | None = None


def plan_entries(entries: Sequence[JobEntry], outdir: Path) -> list[BatchJob]:
    """One job per input log of every entry, each with its entry's options.

    Output names are chosen over all entries together (see :func:`_output_names`).

    Returns:
        Jobs in sorted input order, then one job with a ``problem`` per pattern that
        matches nothing.

    Raises:
        ConfigError: an input matched by two entries.
    """
    owner: dict[Path, int] = {}
    found: list[tuple[Path, int]] = []
    problems: list[tuple[str, int]] = []
    for number, entry in enumerate(entries):
        for pattern in entry.inputs:
            matches = _expand(pattern)
            if not matches:
                problems.append((pattern, number))
            for item in matches:
                key = Path(item).resolve()
                if key not in owner:
                    owner[key] = number
                    found.append((Path(item), number))
                elif owner[key] != number:
                    raise _claimed_twice(item, entry, entries[owner[key]])
    found.sort(key=lambda pair: pair[0])
    names = _output_names([p for p, _ in found])
    jobs = [
        BatchJob(dataclasses.replace(entries[n].template, input_path=p, output_path=outdir / name))
        for (p, n), name in zip(found, names, strict=True)
    ]
    for pattern, n in problems:
        missing = Path(pattern)
        config = dataclasses.replace(
            entries[n].template,
            input_path=missing,
            output_path=outdir / f"{_base_name(missing)}.mcap",
        )
        where = f"{entries[n].label}: " if entries[n].label else ""
        jobs.append(BatchJob(config, problem=f"{where}{pattern}: no such file, directory or match"))
    return jobs


def _claimed_twice(item: str, entry: JobEntry, first: JobEntry) -> ConfigError:
    """The error for an input matched by two entries, naming a manifest entry first."""
    if entry.label is None:
        entry, first = first, entry
    where = first.label or "the command line"
    return ConfigError(f"{entry.label}: {item} is also an input of {where}")
