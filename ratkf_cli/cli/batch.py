"""``ratkf batch``: one run per input log, on a process pool or a Dask cluster."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any

import click

from ratkf_cli.batch import (
    BatchSummary,
    JobEntry,
    JobResult,
    make_executor,
    plan_entries,
    run_batch,
)
from ratkf_cli.batch.freshness import NO_OUTPUT
from ratkf_cli.batch.manifest import Manifest, read_manifest
from ratkf_cli.batch.security import plain_tcp_warning, tls_files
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
from ratkf_cli.config import RunConfig
from ratkf_cli.errors import ConfigError

__all__ = ["batch"]


@click.command(
    epilog="""\b
Examples:
  ratkf batch logs/*.mcap -o results/
  ratkf batch 'fleet/**/*.bag' day2/run_dir -o results/ --workers 2 --method ekf --method rational
  ratkf batch --manifest fleet.toml -o results/ --method rational
  ratkf batch logs/*.mcap -o /shared/results --scheduler tls://10.0.0.5:8786 \\
      --tls-ca-file ca.pem --tls-cert client.pem --tls-key client-key.pem
  ratkf batch logs/*.mcap -o results/ --scheduler local --workers 2

\b
A manifest (fleet.toml) gives inputs their own `ratkf run` options:
  [defaults]
  init-depth = 5
  [[log]]
  input = "robot_a/*.mcap"
  extrinsics = "0.1 0 0.2 -0.5 0.5 -0.5 0.5"
  [[log]]
  input = ["robot_b/day1.bag", "robot_b/day2.bag"]
  pose-topic = "/odom"
"""
)
@click.argument("inputs", nargs=-1)
@click.option(
    "-o",
    "--output-dir",
    "outdir",
    required=True,
    type=click.Path(path_type=Path),
    help="Directory for one output MCAP per input and summary.json.",
)
@click.option(
    "--manifest",
    type=click.Path(path_type=Path),
    default=None,
    help="TOML file of inputs, each [[log]] with its own run options; the options given "
    "here are the defaults under the manifest's.",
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
    help="Run on Dask: tls://host:port of a scheduler (or tcp://, unencrypted), or "
    "'local' for a LocalCluster of --workers processes on 127.0.0.1 (needs ratkf[dask]).",
)
@click.option(
    "--tls-ca-file",
    type=click.Path(path_type=Path),
    default=None,
    help="With a tls:// scheduler: CA certificate (PEM) that signed the scheduler's "
    "certificate. [default: Dask's distributed.comm.tls.ca-file]",
)
@click.option(
    "--tls-cert",
    type=click.Path(path_type=Path),
    default=None,
    help="With a tls:// scheduler: this client's certificate (PEM). "
    "[default: Dask's distributed.comm.tls.client.cert]",
)
@click.option(
    "--tls-key",
    type=click.Path(path_type=Path),
    default=None,
    help="With a tls:// scheduler: this client's private key (PEM). "
    "[default: Dask's distributed.comm.tls.client.key]",
)
@click.option(
    "--force", is_flag=True, help="Rerun every input, even those whose output is up to date."
)
@click.option(
    "--check-content",
    is_flag=True,
    help="Tell a changed input by a SHA-256 of its bytes (recorded in each output), not by "
    "its size and modification time; reads every input once more.",
)
@click.option("--quiet", "-q", is_flag=True, help="No progress bar and no summary table.")
@click.option(
    "--json",
    "as_json",
    is_flag=True,
    help="Print one JSON line per job as it finishes, then the batch summary (summary.json).",
)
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
    manifest: Path | None,
    workers: int | None,
    scheduler: str | None,
    tls_ca_file: Path | None,
    tls_cert: Path | None,
    tls_key: Path | None,
    force: bool,
    check_content: bool,
    quiet: bool,
    as_json: bool,
    fail_on: str | None,
    **options: Any,
) -> None:
    """Run ratkf on every INPUT (files, bag directories or glob patterns).

    Each input gets OUTDIR/<name>.mcap (name from the input; inputs sharing a name are
    told apart by their parent directory). An input whose output is up to date (made by
    this ratkf version, with the same options, from the same input) is skipped and keeps
    its result in OUTDIR/summary.json; any other is rerun, and the summary says why. A bad
    log is reported and the others go on; the exit status is 1 if any input failed, else 3
    if a method's health verdict reached --fail-on. Every option of `ratkf run` applies to
    every input, under those of --manifest.
    """
    if not inputs and manifest is None:
        raise ConfigError("batch needs at least one INPUT or --manifest")
    ctx = click.get_current_context()
    tls = tls_files(tls_ca_file, tls_cert, tls_key)
    entries = []
    if manifest is not None:
        entries += manifest_entries(ctx, read_manifest(manifest), options, force, check_content)
    if inputs:
        template = _template(options, force, check_content)
        entries.append(JobEntry(tuple(inputs), template))
    jobs = plan_entries(entries, outdir)
    executor = make_executor(workers or os.cpu_count() or 1, scheduler, tls)
    warning = plain_tcp_warning(scheduler) if scheduler is not None else None
    if warning is not None:
        click.echo(f"Warning: {warning}", err=True)
    show_progress = not quiet and not as_json and sys.stderr.isatty()
    if as_json:

        def print_line(result: JobResult) -> None:
            click.echo(json.dumps({"event": "job", **result.to_dict()}, sort_keys=True))

        summary = run_batch(jobs, outdir, executor, print_line)
    elif show_progress:
        with click.progressbar(length=len(jobs), label="ratkf batch", file=sys.stderr) as bar:

            def progress(_: JobResult) -> None:
                bar.update(1)

            summary = run_batch(jobs, outdir, executor, progress)
    else:
        summary = run_batch(jobs, outdir, executor)
    if as_json:
        click.echo(json.dumps({"event": "summary", **summary.to_dict()}, sort_keys=True))
    elif not quiet:
        click.echo(batch_text(summary))
    if summary.failed:
        click.echo(f"Error: {summary.failed} of {len(summary.results)} inputs failed", err=True)
        ctx.exit(1)
    verdicts = [str(h["verdict"]) for r in summary.results for h in r.health.values()]
    if health_reached(verdicts, fail_on):
        click.echo(f"Error: a health verdict reached --fail-on {fail_on}", err=True)
        ctx.exit(FAIL_ON_EXIT_CODE)


def _template(options: dict[str, Any], force: bool, check_content: bool) -> RunConfig:
    config = build_run_config(Path("<batch>"), Path("<batch>.mcap"), force=force, **options)
    return dataclasses.replace(config, hash_input=check_content)


def _run_option_keys() -> dict[str, click.Parameter]:
    """Manifest key (``init_depth``, ``method`` …, dashes as underscores) -> run option."""
    keys: dict[str, click.Parameter] = {}
    for p in run_command.params:
        if isinstance(p, click.Option) and p.name in JOB_OPTION_NAMES:
            keys[p.name] = p
            for opt in p.opts:
                keys[opt.lstrip("-").replace("-", "_")] = p
    return keys


def _convert(ctx: click.Context, table: dict[str, Any], label: str, base: Path) -> dict[str, Any]:
    """Manifest options as the values click would give the flags (checked by their types)."""
    keys = _run_option_keys()
    values: dict[str, Any] = {}
    for key, raw in table.items():
        param = keys.get(key.replace("-", "_"))
        if param is None or param.name is None:
            raise ConfigError(f"{label}: unknown option {key!r} (keys are `ratkf run` flags)")
        value = raw
        if param.multiple and not isinstance(value, list):
            value = [value]
        try:
            converted = param.type_cast_value(ctx, value)
        except click.BadParameter as err:
            raise ConfigError(f"{label}: {key}: {err.message}") from err
        if isinstance(converted, Path) and not converted.is_absolute():
            converted = base / converted
        values[param.name] = converted
    return values


def manifest_entries(
    ctx: click.Context,
    manifest: Manifest,
    options: dict[str, Any],
    force: bool,
    check_content: bool,
) -> list[JobEntry]:
    """One job entry per ``[[log]]``: its options over ``[defaults]`` over ``options``.

    Raises:
        ConfigError: an unknown key or a bad value, naming the entry.
    """
    defaults = _convert(ctx, manifest.defaults, f"{manifest.path} [defaults]", manifest.base)
    entries = []
    for entry in manifest.entries:
        merged = {**options, **defaults, **_convert(ctx, entry.options, entry.label, manifest.base)}
        try:
            template = _template(merged, force, check_content)
        except ConfigError as err:
            raise ConfigError(f"{entry.label}: {err}") from err
        entries.append(JobEntry(entry.inputs, template, entry.label))
    return entries


def _status(result: JobResult) -> str:
    return "skipped (complete)" if result.status == "skipped" else result.status


def batch_text(summary: BatchSummary) -> str:
    """The end-of-batch table: one row per input, then errors and why jobs were rerun."""
    methods = sorted({m for r in summary.results for m in r.landmarks})
    verdicts = sorted({m for r in summary.results for m in r.health})
    header = ["input", "status", "s", "images"]
    for m in methods:
        header += [f"{m} lm", f"{m} div"] + ([f"{m} health"] if m in verdicts else [])
    rows = []
    for r in summary.results:
        row: list[object] = [r.input, _status(r), f"{r.duration_s:.1f}", r.images]
        for m in methods:
            row += [r.landmarks.get(m, ""), r.diverged.get(m, "")]
            if m in verdicts:
                row.append(r.health.get(m, {}).get("verdict", ""))
        rows.append(row)
    lines = [format_table(header, rows)]
    for r in summary.results:
        if r.status != "skipped" and r.reason not in (None, NO_OUTPUT):
            lines.append(f"{r.input}: rerun: {r.reason}")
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
