"""``ratkf batch``: one run per input log, on a process pool or a Dask cluster."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import click

from ratkf_cli.batch import BatchSummary, JobResult, make_executor, plan_jobs, run_batch
from ratkf_cli.cli.options import load_config_file
from ratkf_cli.cli.run import (
    FAIL_ON_EXIT_CODE,
    JOB_OPTION_NAMES,
    build_run_config,
    fail_on_option,
    health_reached,
)
from ratkf_cli.cli.run import run as run_command
from ratkf_cli.cli.table import format_table

__all__ = ["batch"]


@click.command(
    epilog="""\b
Examples:
  ratkf batch logs/*.mcap -o results/
  ratkf batch 'fleet/**/*.bag' day2/run_dir -o results/ --workers 2 --method ekf --method rational
  ratkf batch logs/*.mcap -o /shared/results --scheduler tcp://10.0.0.5:8786
  ratkf batch logs/*.mcap -o results/ --scheduler local --workers 2
"""
)
@click.argument("inputs", nargs=-1, required=True)
@click.option(
    "-o",
    "--output-dir",
    "outdir",
    required=True,
    type=click.Path(path_type=Path),
    help="Directory for one output MCAP per input and summary.json.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Worker processes. [default: the CPU count]",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="Run on Dask: tcp://host:port of a scheduler, or 'local' for a "
    "LocalCluster of --workers processes (needs ratkf[dask]).",
)
@click.option("--force", is_flag=True, help="Redo inputs whose output is already complete.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar and no summary table.")
@click.option("--json", "as_json", is_flag=True, help="Print the batch summary as JSON.")
@fail_on_option
@click.option(
    "--config",
    type=click.Path(dir_okay=False),
    is_eager=True,
    expose_value=False,
    callback=load_config_file,
    help="TOML file of option defaults (keys are flag names, e.g. init-depth = 10).",
)
def batch(
    inputs: tuple[str, ...],
    outdir: Path,
    workers: int | None,
    scheduler: str | None,
    force: bool,
    quiet: bool,
    as_json: bool,
    fail_on: str | None,
    **options: Any,
) -> None:
    """Run ratkf on every INPUT (files, bag directories or glob patterns).

    Each input gets OUTDIR/<name>.mcap (name from the input; inputs sharing a name are
    told apart by their parent directory). An input whose output is already complete is
    skipped unless --force. A bad log is reported and the others go on; the exit status
    is 1 if any input failed, else 3 if a method's health verdict reached --fail-on.
    Every option of `ratkf run` applies to every input.
    """
    template = build_run_config(Path("<batch>"), Path("<batch>.mcap"), force=force, **options)
    jobs = plan_jobs(inputs, outdir, template)
    executor = make_executor(workers or os.cpu_count() or 1, scheduler)
    show_progress = not quiet and not as_json and sys.stderr.isatty()
    if show_progress:
        with click.progressbar(length=len(jobs), label="ratkf batch", file=sys.stderr) as bar:

            def progress(_: JobResult) -> None:
                bar.update(1)

            summary = run_batch(jobs, outdir, executor, progress)
    else:
        summary = run_batch(jobs, outdir, executor)
    if as_json:
        click.echo(json.dumps(summary.to_dict(), indent=2))
    elif not quiet:
        click.echo(batch_text(summary))
    if summary.failed:
        click.echo(f"Error: {summary.failed} of {len(summary.results)} inputs failed", err=True)
        click.get_current_context().exit(1)
    verdicts = [str(h["verdict"]) for r in summary.results for h in r.health.values()]
    if health_reached(verdicts, fail_on):
        click.echo(f"Error: a health verdict reached --fail-on {fail_on}", err=True)
        click.get_current_context().exit(FAIL_ON_EXIT_CODE)


def batch_text(summary: BatchSummary) -> str:
    """The end-of-batch table: one row per input."""
    methods = sorted({m for r in summary.results for m in r.landmarks})
    header = ["input", "status", "s", "images"]
    for m in methods:
        header += [f"{m} lm", f"{m} div", f"{m} health"]
    rows = []
    for r in summary.results:
        row: list[object] = [r.input, r.status, f"{r.duration_s:.1f}", r.images]
        for m in methods:
            health = r.health.get(m, {})
            row += [r.landmarks.get(m, ""), r.diverged.get(m, ""), health.get("verdict", "")]
        rows.append(row)
    lines = [format_table(header, rows)]
    for r in summary.results:
        for m, health in sorted(r.health.items()):
            findings = health.get("findings", [])
            for f in findings if isinstance(findings, list) else []:
                lines.append(f"{r.input}: {m} {f['level']} {f['code']}: {f['message']}")
    for r in summary.results:
        if r.error:
            lines.append(r.error if r.error.startswith(r.input) else f"{r.input}: {r.error}")
    lines.append(f"{summary.executor}, {summary.elapsed_s:.1f} s; report {summary.summary_path}")
    return "\n".join(lines)


# every option of `ratkf run` that describes the job applies to each input of the batch
batch.params.extend(p for p in run_command.params if p.name in JOB_OPTION_NAMES)
