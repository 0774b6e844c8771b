"""Running and summarising a batch of runs (planned by :mod:`ratkf_cli.batch.plan`)."""

from __future__ import annotations

import dataclasses
import json
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ratkf_cli import __version__, atomic, partials
from ratkf_cli.batch.executors import Executor
from ratkf_cli.batch.freshness import is_complete_output, output_state
from ratkf_cli.batch.plan import BatchJob
from ratkf_cli.errors import LogWriteError, RatkfError
from ratkf_cli.provenance import effective_options, options_digest

__all__ = ["BatchSummary", "JobResult", "is_complete_output", "run_batch", "run_job"]

#: Name of the machine-readable batch report inside the output directory.
SUMMARY_NAME = "summary.json"


@dataclass(frozen=True, slots=True)
class JobResult:
    """Outcome of one job (one record of ``summary.json``).

    Attributes:
        input: input path as given.
        output: output MCAP path.
        status: ``ok``, ``skipped`` (complete output already there), ``failed``, or
            ``pending`` (in a ``summary.json`` written while the batch runs).
        reason: why the job ran (``"no output yet"``, ``"options changed: …"``,
            ``"--force"`` …) or, for a skipped job, ``"complete"``.
        duration_s: wall time of the run, seconds (a skipped job keeps its run's).
        images: images processed.
        landmarks: landmarks per method.
        diverged: diverged landmarks per method.
        methods: every per-method figure of the run summary (``ratkf run --json``'s
            ``methods``), by method name.
        skipped_messages: input messages skipped per reason.
        warnings: the run's warnings.
        options_sha256: canonical digest of the job's options and ratkf version.
        health: health verdict per method (``verdict`` and ``findings``, as ``ratkf run
            --json`` gives them); empty for a job that did not run.
        error: the one-line error for a failed job, else ``None``.
        traceback: the traceback of an unexpected exception (a bug), else ``None``.
    """

    input: str
    output: str
    status: str
    reason: str | None = None
    duration_s: float = 0.0
    images: int = 0
    landmarks: dict[str, int] = field(default_factory=dict)
    diverged: dict[str, int] = field(default_factory=dict)
    methods: dict[str, dict[str, Any]] = field(default_factory=dict)
    skipped_messages: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    options_sha256: str | None = None
    health: dict[str, dict[str, object]] = field(default_factory=dict)
    error: str | None = None
    traceback: str | None = None

    def to_dict(self) -> dict[str, object]:
        """JSON-ready record (stable keys)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> JobResult:
        """A record read back from ``summary.json`` (unknown keys are ignored).

        Raises:
            TypeError, ValueError: not a job record.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        result = cls(**{k: v for k, v in data.items() if k in known})
        if not isinstance(result.input, str) or not isinstance(result.output, str):
            raise ValueError("not a job record")
        return result


@dataclass(frozen=True, slots=True)
class BatchSummary:
    """Every job's result, in input order, and where the report was written.

    ``complete`` is false in the ``summary.json`` written while the batch runs (jobs not
    finished yet are ``pending``) and in that of a batch that stopped; ``error`` is the
    one-line error that stopped it (e.g. the Dask scheduler cannot be reached), or ``None``.
    """

    results: tuple[JobResult, ...]
    summary_path: Path
    elapsed_s: float
    executor: str
    complete: bool = True
    error: str | None = None

    @property
    def failed(self) -> int:
        """Number of failed jobs."""
        return sum(r.status == "failed" for r in self.results)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready report (the content of ``summary.json``)."""
        statuses = ("ok", "skipped", "failed") + (() if self.complete else ("pending",))
        counts = {s: sum(r.status == s for r in self.results) for s in statuses}
        return {
            "ratkf_version": __version__,
            "executor": self.executor,
            "elapsed_s": self.elapsed_s,
            "complete": self.complete,
            "error": self.error,
            "counts": counts,
            "jobs": [r.to_dict() for r in self.results],
        }


def run_job(job: BatchJob) -> JobResult:
    """Run one job (overwriting its output), never raising: failures become ``failed``.

    This is the function the executors ship to their workers (it is picklable).
    Whether a job needs to run at all is decided by :func:`run_batch`.
    """
    from ratkf_cli.pipeline import run

    config = job.config
    started = time.perf_counter()
    base = JobResult(str(config.input_path), str(config.output_path), "failed")
    if job.problem is not None:
        return dataclasses.replace(base, error=job.problem)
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
    methods = {m: s.to_dict() for m, s in summary.methods.items()}
    return dataclasses.replace(
        base,
        status="ok",
        duration_s=time.perf_counter() - started,
        images=summary.images_processed,
        landmarks={m: s.landmarks for m, s in summary.methods.items()},
        diverged={m: s.diverged for m, s in summary.methods.items()},
        methods=json.loads(json.dumps(methods)),
        skipped_messages=dict(sorted(summary.skipped.items())),
        warnings=list(summary.warnings),
        health={m: s.health.to_dict() for m, s in summary.methods.items()},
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
    """Run the jobs whose output is missing or stale on ``executor``; keep the others.

    A job is skipped when its output is complete (see
    :func:`ratkf_cli.batch.freshness.output_state`) and ``outdir/summary.json`` holds its
    result from the run that made it: the result is kept, marked ``skipped`` with reason
    ``complete``. Every other job runs (``--force``: every job), with the reason.
    ``summary.json`` is rewritten atomically as jobs finish (``complete: false`` and
    ``pending`` jobs until the end), so an interrupted batch keeps what it finished.

    Args:
        jobs: from :func:`plan_jobs` or :func:`plan_entries`.
        outdir: output directory (created if missing).
        executor: where the jobs run.
        progress: called with each result as it is known (skipped ones first).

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
    report = _SummaryFile(outdir / SUMMARY_NAME, executor.description, started)
    previous = report.previous_results()
    results: list[JobResult] = []
    to_run: list[int] = []
    for job in jobs:
        result = _decide(job, previous)
        results.append(result)
        if result.status == "pending":
            to_run.append(len(results) - 1)
        elif progress is not None:
            progress(result)
    report.write(results, complete=False, now=True)
    failure: str | None = None
    try:
        pending = [jobs[i] if executor.shares_cwd else _absolute(jobs[i]) for i in to_run]
        for k, result in executor.run_unordered(run_job, pending):
            i = to_run[k]
            done = dataclasses.replace(
                result,
                input=results[i].input,
                output=results[i].output,
                reason=results[i].reason,
                options_sha256=results[i].options_sha256,
            )
            results[i] = done
            if progress is not None:
                progress(done)
            report.write(results, complete=False)
    except RatkfError as err:  # e.g. the cluster cannot be reached
        failure = " ".join(str(err).split())
        raise
    finally:
        stopped = [r for r in results if r.status == "pending"]
        for r in stopped:  # a worker stopped mid-run leaves its partial file
            atomic.partial_path(Path(r.output)).unlink(missing_ok=True)
        if stopped or failure:
            report.write(results, complete=False, now=True, quiet=True, error=failure)
    return report.write(results, complete=True, now=True)


def _absolute(job: BatchJob) -> BatchJob:
    """The job with absolute paths, for workers whose working directory is not ours."""
    c = job.config
    intrinsics = c.intrinsics_path.absolute() if c.intrinsics_path is not None else None
    config = dataclasses.replace(
        c,
        input_path=c.input_path.absolute(),
        output_path=c.output_path.absolute(),
        intrinsics_path=intrinsics,
    )
    return dataclasses.replace(job, config=config)


def _decide(job: BatchJob, previous: dict[str, JobResult]) -> JobResult:
    """The kept result of a job that needs no run, or a ``pending`` one with its reason."""
    config = job.config
    base = JobResult(str(config.input_path), str(config.output_path), "pending")
    if job.problem is not None:
        return dataclasses.replace(base, status="failed", error=job.problem)
    if config.force:
        digest = options_digest(effective_options(config), __version__)
        return dataclasses.replace(base, reason="--force", options_sha256=digest)
    state = output_state(config)
    record = previous.get(str(config.output_path))
    if (
        state.complete
        and record is not None
        and record.status in ("ok", "skipped")
        and record.options_sha256 == state.options_sha256
    ):
        kept = dataclasses.replace(record, input=base.input, status="skipped", reason="complete")
        return kept
    reason = state.reason if not state.complete else "complete, but no result in summary.json"
    return dataclasses.replace(base, reason=reason, options_sha256=state.options_sha256)


class _SummaryFile:
    """``summary.json``: the previous batch's results, rewritten atomically as jobs end."""

    #: Seconds between two rewrites while the batch runs.
    MIN_INTERVAL_S = 0.5

    def __init__(self, path: Path, executor: str, started: float) -> None:
        self.path = path
        self.executor = executor
        self.started = started
        self.last_write = -1e9

    def previous_results(self) -> dict[str, JobResult]:
        """Job results of the last batch in this directory, by output path ({} if none)."""
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            records = [JobResult.from_dict(d) for d in data["jobs"]]
        except (OSError, ValueError, TypeError, KeyError):
            return {}
        return {r.output: r for r in records}

    def write(
        self,
        results: Sequence[JobResult],
        *,
        complete: bool,
        now: bool = False,
        quiet: bool = False,
        error: str | None = None,
    ) -> BatchSummary:
        """Write the summary (at most every :attr:`MIN_INTERVAL_S` unless ``now``)."""
        summary = BatchSummary(
            results=tuple(results),
            summary_path=self.path,
            elapsed_s=time.perf_counter() - self.started,
            executor=self.executor,
            complete=complete,
            error=error,
        )
        if now or time.monotonic() - self.last_write >= self.MIN_INTERVAL_S:
            try:
                _write_json_atomically(self.path, summary.to_dict())
            except LogWriteError:
                if not quiet:
                    raise
            self.last_write = time.monotonic()
        return summary


def _write_json_atomically(path: Path, data: dict[str, object]) -> None:
    try:
        atomic.write_atomic(path, json.dumps(data, indent=2, sort_keys=True) + "\n")
    except OSError as err:  # an interrupt leaves no partial file either
        raise LogWriteError(f"{path}: cannot write batch summary: {err.strerror}") from err
