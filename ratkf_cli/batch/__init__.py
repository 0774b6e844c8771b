"""Many logs at once: one ``ratkf run`` per input on a process pool or a Dask cluster."""

from __future__ import annotations

from ratkf_cli.batch.executors import DaskExecutor, Executor, ProcessPoolExecutor, make_executor
from ratkf_cli.batch.freshness import OutputState, output_state
from ratkf_cli.batch.jobs import BatchSummary, JobResult, is_complete_output, run_batch, run_job
from ratkf_cli.batch.plan import BatchJob, JobEntry, plan_entries, plan_jobs

__all__ = [
    "BatchJob",
    "BatchSummary",
    "DaskExecutor",
    "Executor",
    "JobEntry",
    "JobResult",
    "OutputState",
    "ProcessPoolExecutor",
    "is_complete_output",
    "make_executor",
    "output_state",
    "plan_entries",
    "plan_jobs",
    "run_batch",
    "run_job",
]
