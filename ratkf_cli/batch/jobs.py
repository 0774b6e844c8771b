"""Planning, running and summarising a batch of runs."""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import hashlib
import json
import os
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader

from ratkf_cli import partials
from ratkf_cli.batch.executors import Executor
from ratkf_cli.config import RunConfig
from ratkf_cli.errors import ConfigError, LogWriteError, RatkfError

__all__ = [
    "BatchJob",
    "BatchSummary",
    "JobResult",
    "is_complete_output",
    "plan_jobs",
    "run_batch",
    "run_job",
]

#: Name of the machine-readable batch report inside the output directory.
SUMMARY_NAME = "summary.json"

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


@dataclass(frozen=True, slots=True)
class JobResult:
    """Outcome of one job.

    Attributes:
        input: input path as given.
        output: output MCAP path.
        status: ``ok``, ``skipped`` (complete output already there) or ``failed``.
        duration_s: wall time of the job, seconds.
        images: images processed.
        landmarks: landmarks per method.
        diverged: diverged landmarks per method.
        error: the one-line error for a failed job, else ``None``.
        traceback: the traceback of an unexpected exception (a bug), else ``None``.
    """

    input: str
    output: str
    status: str
    duration_s: float = 0.0
    images: int = 0
    landmarks: dict[str, int] = field(default_factory=dict)
    diverged: dict[str, int] = field(default_factory=dict)
    error: str | None = None
    traceback: str | None = None

    def to_dict(self) -> dict[str, object]:
        """JSON-ready record (stable keys)."""
        return dataclasses.asdict(self)


@dataclass(frozen=True, slots=True)
class BatchSummary:
    """Every job's result, in input order, and where the report was written."""

    results: tuple[JobResult, ...]
    summary_path: Path
    elapsed_s: float
    executor: str

    @property
    def failed(self) -> int:
        """Number of failed jobs."""
        return sum(r.status == "failed" for r in self.results)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready report (the content of ``summary.json``)."""
        counts = {s: sum(r.status == s for r in self.results) for s in ("ok", "skipped", "failed")}
        return {
            "executor": self.executor,
            "elapsed_s": self.elapsed_s,
            "counts": counts,
            "jobs": [r.to_dict() for r in self.results],
        }


def _expand(pattern: str) -> list[str]:
    """Paths for one INPUT: itself when it exists, else its glob matches (sorted)."""
    if os.path.exists(pattern):
        return [pattern]
    return sorted(glob.glob(pattern, recursive=True))


def _base_name(path: Path) -> str:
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
    """One job per input log (files, bag directories or glob patterns).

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
    paths: list[Path] = []
    problems: list[str] = []
    for pattern in inputs:
        found = _expand(pattern)
        if not found:
            problems.append(pattern)
        for item in found:
            p = Path(item)
            if p not in paths:
                paths.append(p)
    paths.sort()
    names = _output_names(paths)
    jobs = [
        BatchJob(dataclasses.replace(template, input_path=p, output_path=outdir / name))
        for p, name in zip(paths, names, strict=True)
    ]
    for pattern in problems:
        missing = Path(pattern)
        config = dataclasses.replace(
            template, input_path=missing, output_path=outdir / f"{_base_name(missing)}.mcap"
        )
        jobs.append(BatchJob(config, problem=f"{pattern}: no such file, directory or match"))
    return jobs


def is_complete_output(path: Path) -> bool:
    """Whether ``path`` is a finished ratkf output (MCAP summary and ``ratkf`` metadata)."""
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            if reader.get_summary() is None:
                return False
            return any(m.name == "ratkf" for m in reader.iter_metadata())
    except (OSError, McapError, ValueError, EOFError):
        return False


def run_job(job: BatchJob) -> JobResult:
    """Run one job, never raising: failures become a ``failed`` result.

    This is the function the executors ship to their workers (it is picklable).
    """
    from ratkf_cli.pipeline import run

    config = job.config
    started = time.perf_counter()
    base = JobResult(str(config.input_path), str(config.output_path), "failed")
    if job.problem is not None:
        return dataclasses.replace(base, error=job.problem)
    if not config.force and is_complete_output(config.output_path):
        return dataclasses.replace(base, status="skipped")
    try:
        _limit_threads()
        summary = run(dataclasses.replace(config, force=True))
    except RatkfError as err:
        return dataclasses.replace(
            base, duration_s=time.perf_counter() - started, error=" ".join(str(err).split())
        )
    except Exception as err:  # a bug in one job must not stop the others
        return dataclasses.replace(
            base,
            duration_s=time.perf_counter() - started,
            error=f"internal error {type(err).__name__}: {err}",
            traceback=traceback.format_exc(),
        )
    except BaseException:  # stopped by a signal: also a partial no with-block covered
        partials.remove_all()
        raise
    return dataclasses.replace(
        base,
        status="ok",
        duration_s=time.perf_counter() - started,
        images=summary.images_processed,
        landmarks={m: s.landmarks for m, s in summary.methods.items()},
        diverged={m: s.diverged for m, s in summary.methods.items()},
    )


def _limit_threads() -> None:
    """One OpenCV thread per worker process: the pool already uses every core."""
    import cv2

    cv2.setNumThreads(1)


def run_batch(
    jobs: Sequence[BatchJob],
    outdir: Path,
    executor: Executor,
    progress: Callable[[JobResult], None] | None = None,
) -> BatchSummary:
    """Run every job on ``executor`` and write ``outdir/summary.json``.

    Args:
        jobs: from :func:`plan_jobs`.
        outdir: output directory (created if missing).
        executor: where the jobs run.
        progress: called with each result as it completes.

    Returns:
        Results in job order.

    Raises:
        LogWriteError: the output directory or the summary cannot be written.
    """
    started = time.perf_counter()
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise LogWriteError(f"{outdir}: cannot create output directory: {err.strerror}") from err
    results: dict[int, JobResult] = {}
    for index, result in executor.run_unordered(run_job, list(jobs)):
        results[index] = result
        if progress is not None:
            progress(result)
    summary = BatchSummary(
        results=tuple(results[i] for i in range(len(jobs))),
        summary_path=outdir / SUMMARY_NAME,
        elapsed_s=time.perf_counter() - started,
        executor=executor.description,
    )
    _write_json_atomically(summary.summary_path, summary.to_dict())
    return summary


def _write_json_atomically(path: Path, data: dict[str, object]) -> None:
    partial = path.with_name(path.name + ".partial")
    partials.track(partial)
    try:
        partial.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        os.replace(partial, path)
    except BaseException as err:  # also an interrupt: no partial file outlives it
        with contextlib.suppress(OSError):
            partial.unlink()
        partials.untrack(partial)
        if isinstance(err, OSError):
            raise LogWriteError(f"{path}: cannot write batch summary: {err.strerror}") from err
        raise
    partials.untrack(partial)
