"""``ratkf eval``: score a run's landmarks against ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ratkf_cli.cli.table import format_table
from ratkf_cli.evaluation import EvalConfig, EvalReport, evaluate

__all__ = ["eval_command", "report_text"]


@click.command(
    "eval",
    epilog="""\b
Examples:
  ratkf eval out.mcap --truth sample_logs/corridor.mcap.truth.json
  ratkf eval out.mcap --truth rgbd.mcap --plot plots/ --json
  ratkf eval out.mcap --truth survey_points.csv --method rational

\b
TRUTH is one of:
  *.truth.json   the scene truth written by ratkf simulate (true camera pose)
  a log          a depth image topic (16UC1 mm or 32FC1 m, registered to the
                 camera), placed with the run's camera pose
  *.csv, *.json  known world points (columns x,y,z), matched to the point
                 nearest each landmark's first viewing ray
Errors are in cm and % of the true depth in the first camera; gross = over
25 %; integrity = NEES within the chi-square(3) 99.7 % bound; ANEES = mean NEES
(3 if consistent); q4/q1 = ANEES of the landmarks first seen in the last quarter
of the log over that of the first quarter (1 if consistency does not drift);
corr % = updates with r < 1.""",
)
@click.argument("output", type=click.Path(path_type=Path))
@click.option(
    "--truth",
    "truth",
    required=True,
    type=click.Path(path_type=Path),
    help="Truth source: a .truth.json, a log with a depth topic, or a .csv/.json of points.",
)
@click.option(
    "--method",
    "methods",
    multiple=True,
    help="Method to score; repeat for several. [default: every method of OUTPUT]",
)
@click.option(
    "--min-sightings",
    type=click.IntRange(min=1),
    default=6,
    show_default=True,
    help="Score landmarks seen in at least N images.",
)
@click.option(
    "--truth-depth-topic",
    default=None,
    help="Depth image topic of the truth log (auto when there is one).",
)
@click.option(
    "--truth-max-dt",
    type=click.FloatRange(min=0),
    default=None,
    help="Largest gap (s) between a landmark's first image and its depth image. "
    "[default: 0.005; 0.02 for a TUM folder, TUM's association tolerance]",
)
@click.option(
    "--depth-interpolation",
    type=click.Choice(["nearest", "bilinear"]),
    default="nearest",
    show_default=True,
    help="Depth at the first raw pixel: nearest pixel (no mixing across edges) or bilinear.",
)
@click.option(
    "--match-radius",
    type=click.FloatRange(min=0, min_open=True),
    default=0.05,
    show_default=True,
    help="Points truth: largest distance (m) from a landmark's first ray to its point.",
)
@click.option(
    "--plot",
    "plot_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Write PNG plots into DIR (needs ratkf[plot]).",
)
@click.option(
    "--truth-pose",
    type=click.Choice(["true", "run"]),
    default="true",
    show_default=True,
    help="Scene truth: place it with the simulator's true camera pose or with the run's "
    "(as depth and points truths do).",
)
@click.option(
    "--edge-radius",
    type=click.IntRange(min=0),
    default=3,
    show_default=True,
    help="Scene/depth truth: a landmark whose first pixel has a depth edge within this many "
    "px (the corner detector's 7x7 block) has no single true point and is not scored "
    "(reason depth_edge); 0 scores it.",
)
@click.option(
    "--edge-jump",
    type=click.FloatRange(min=0, min_open=True),
    default=0.1,
    show_default=True,
    help="Relative depth jump between adjacent pixels that makes a depth edge.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def eval_command(
    output: Path,
    truth: Path,
    methods: tuple[str, ...],
    min_sightings: int,
    truth_depth_topic: str | None,
    truth_max_dt: float | None,
    depth_interpolation: str,
    match_radius: float,
    plot_dir: Path | None,
    truth_pose: str,
    edge_radius: int,
    edge_jump: float,
    as_json: bool,
) -> None:
    """Score the landmarks of a ratkf run OUTPUT against ground truth.

    Accuracy (error quantiles, gross errors, divergence) and consistency (NEES,
    integrity) per method, as a table or --json; --plot writes the pictures.
    """
    config = EvalConfig(
        output_path=output,
        truth_path=truth,
        methods=tuple(dict.fromkeys(methods)),
        min_sightings=min_sightings,
        plot_dir=plot_dir,
        truth_depth_topic=truth_depth_topic,
        depth_max_dt_s=truth_max_dt,
        depth_interpolation=depth_interpolation,
        match_radius_m=match_radius,
        truth_pose=truth_pose,
        edge_radius_px=edge_radius,
        edge_jump=edge_jump,
    )
    report = evaluate(config)
    if as_json:
        click.echo(json.dumps(report.to_dict(), indent=2, allow_nan=False))
    else:
        click.echo(report_text(report))


def report_text(report: EvalReport) -> str:
    """The terminal report: truth line, the per-method table, plots written."""
    lines = [f"{report.config.output_path} vs {report.truth.source} ({report.truth.kind} truth)"]
    lines += [f"  {n}" for n in report.notes]
    header, rows = report.table_rows()
    lines += ["", format_table(header, rows)]
    for m in report.metrics:
        if m.no_truth:
            why = ", ".join(f"{k} {v}" for k, v in sorted(m.no_truth.items()))
            lines.append(f"{m.method}: {m.eligible - m.scored} eligible landmarks unscored ({why})")
    if report.plots:
        lines += ["", f"plots: {', '.join(str(p) for p in report.plots)}"]
    return "\n".join(lines)
