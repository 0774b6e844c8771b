"""Many logs at once: one ``ratkf run`` per input on a process pool or a Dask cluster."""

from __future__ import annotations

from ratkf_cli.batch.executors import DaskExecutor, Executor, ProcessPoolExecutor, make_executor
from ratkf_cli.batch.jobs import (
    BatchJob,
    BatchSummary,
    JobResult,
    is_complete_output,
    plan_jobs,
    run_batch,
    run_job,
)

__all__ = [
    "BatchJob",
    "BatchSummary",
    "DaskExecutor",
    "Executor",
    "JobResult",
    "ProcessPoolExecutor",
    "is_complete_output",
    "make_executor",
    "plan_jobs",
    "run_batch",
    "run_job",
]
