"""``ratkf run``: estimate landmarks from a log and write an MCAP."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import click

from ratkf_cli.cli.options import POSITIVE, load_config_file, on_corrupt_option
from ratkf_cli.cli.table import format_table
from ratkf_cli.config import (
    RunConfig,
    parse_extrinsics,
    parse_pose_sigma,
    parse_pose_tf,
    tracker_for_budget,
)
from ratkf_cli.errors import LogWriteError
from ratkf_cli.estimation import METHODS, FilterParams
from ratkf_cli.health.verdict import LEVELS
from ratkf_cli.pipeline import RunSummary
from ratkf_cli.pipeline import run as run_pipeline
from ratkf_cli.tracking.klt import TRACKER_KINDS

__all__ = [
    "FAIL_ON_EXIT_CODE",
    "JOB_OPTION_NAMES",
    "build_run_config",
    "fail_on_option",
    "health_reached",
    "run",
    "summary_text",
]

#: Exit status of ``run`` and ``batch`` when a method's health reaches ``--fail-on``.
FAIL_ON_EXIT_CODE = 3

#: ``--fail-on warn|bad``, shared with ``ratkf batch``.
fail_on_option = click.option(
    "--fail-on",
    type=click.Choice(["warn", "bad"]),
    default=None,
    help="Exit with status 3 when a method's health verdict is this level or worse "
    "(for CI); the output is written all the same.",
)


def health_reached(verdicts: list[str], fail_on: str | None) -> bool:
    """Whether any of ``verdicts`` (``ok``/``warn``/``bad``) is at ``fail_on`` or worse."""
    if fail_on is None:
        return False
    return any(LEVELS.index(v) >= LEVELS.index(fail_on) for v in verdicts)


@click.command(
    epilog="""\b
Examples:
  ratkf run sample_logs/corridor.mcap -o out.mcap
  ratkf run bag_dir -o out.mcap --method ekf --method rational --init-depth 10
  ratkf run log.mcap -o out.mcap --camera-topic /cam0/image_raw --pose-topic /odom \\
      --extrinsics "0.1 0 0.2 -0.5 0.5 -0.5 0.5" --json
  ratkf run sample_logs/corridor.mcap -o out.mcap --layout out.layout.json
  ratkf run rgbd_dataset_freiburg3_long_office_household -o out.mcap --tracker orb
"""
)
@click.argument("log", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    "output",
    required=True,
    type=click.Path(path_type=Path),
    help="Output MCAP file (written to OUT.partial, then renamed).",
)
@click.option(
    "--method",
    "methods",
    multiple=True,
    type=click.Choice(METHODS),
    help="Filter method; repeat to run several side by side. batch is the offline "
    "reference (each track's multi-view least-squares optimum; it uses the future); "
    "refined is batch with outlier rejection (reprojection > 4 px, angle < 1.5 deg, "
    "depth sigma > 2 %): its final map's landmarks with updates > 0. [default: rational]",
)
@click.option(
    "--init-depth",
    type=POSITIVE,
    default=3.0,
    show_default=True,
    help="Depth (m) at which a new landmark is put on its viewing ray.",
)
@click.option(
    "--init-depth-sigma",
    type=POSITIVE,
    default=None,
    help="Initial std dev along the ray (m). [default: half the init depth]",
)
@click.option(
    "--pixel-sigma",
    type=POSITIVE,
    default=1.0,
    show_default=True,
    help="Pixel noise std dev of a tracked point (px).",
)
@click.option(
    "--tracker-drift",
    type=click.FloatRange(min=0.0),
    default=0.2,
    show_default=True,
    help="Tracker drift (px per image of track age): a sighting k images after the first "
    "has pixel variance pixel-sigma^2 + (drift k)^2. 0 for white noise only.",
)
@click.option(
    "--residual-scaling/--no-residual-scaling",
    default=True,
    show_default=True,
    help="Scale each landmark's covariance by its residual variance factor: how far its "
    "sightings are from the estimate's projections against the white pixel and pose noise "
    "(the tracker's correlated drift). Estimates are unchanged.",
)
@click.option(
    "--drift-consider/--no-drift-consider",
    default=True,
    show_default=True,
    help="Report covariances with the tracker drift as a velocity shared by a track's "
    "sightings (prior N(0, tracker-drift^2), a consider parameter). Estimates are unchanged.",
)
@click.option(
    "--misfit-scaling/--no-misfit-scaling",
    default=True,
    show_default=True,
    help="Scale each landmark's covariance by its tracker misfit factor: how much worse its "
    "KLT patch matched than its image's typical tracks (a corner on a depth edge). "
    "Descriptor tracks (orb, sift) have no patch error: factor 1. Not in refined's map. "
    "Estimates are unchanged.",
)
@click.option(
    "--misfit-weighting/--no-misfit-weighting",
    default=False,
    show_default=True,
    help="batch: weigh each sighting by its tracker misfit m (pixel variance times "
    "max(1, m^2)). Off: it costs batch's p90 error and the filters' (README, 'The offline "
    "optimum'). Changes batch's estimates.",
)
@click.option("--camera-topic", default=None, help="Image topic (auto when there is one).")
@click.option(
    "--pose-topic",
    default=None,
    help="Pose topic: Odometry, PoseStamped, PoseWithCovarianceStamped, TransformStamped, "
    "foxglove.PoseInFrame (auto when there is one); with --pose-tf, the dynamic tf topic.",
)
@click.option(
    "--pose-tf",
    default=None,
    metavar="PARENT:CHILD",
    help="Take the pose from dynamic /tf: the chain PARENT <- CHILD (e.g. odom:base_link), "
    "each link interpolated at the image stamp.",
)
@click.option(
    "--pose-sigma",
    default=None,
    metavar='"POS_M ROT_DEG"',
    help="Pose std devs (m, degrees) replacing the pose covariance (diagonal); for sources "
    "without one (PoseStamped, PoseInFrame, /tf), which otherwise get 0.01 m and 0.2 deg "
    "with a warning, or with a wrong one.",
)
@click.option(
    "--intrinsics",
    default=None,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Camera calibration YAML (ROS camera_calibration or Kalibr camchain) for logs "
    "without CameraInfo.",
)
@click.option(
    "--extrinsics",
    default=None,
    metavar='"X Y Z QX QY QZ QW"',
    help="Camera optical frame in the pose's child frame (m, quaternion), "
    "instead of the /tf_static chain.",
)
@click.option(
    "--max-features",
    type=click.IntRange(min=1),
    default=300,
    show_default=True,
    help="Tracked features kept at most.",
)
@click.option(
    "--tracker",
    type=click.Choice(TRACKER_KINDS),
    default="auto",
    show_default=True,
    help="Feature tracker: klt (optical flow, small motion between images), orb or sift "
    "(descriptor tracks matched with a ratio test inside the epipolar gate of the two poses "
    "and their covariance; a landmark seen again within 3 images keeps its track), or auto: "
    "klt at 5 Hz and above, orb below (the run summary says what it chose).",
)
@click.option(
    "--reidentify",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    metavar="N",
    help="klt: keep a lost track N images and continue it (same id, same landmark) when "
    "its corner is detected again: on both epipolar lines of its sightings, with a close "
    "ORB descriptor and a Lucas-Kanade check from the image it was last seen in. 0: a "
    "track ends where its optical flow fails.",
)
@click.option(
    "--map-every",
    type=click.IntRange(min=1),
    default=None,
    help="Also write a snapshot of every landmark so far every N images (default: only "
    "the final map after the last image; snapshots make the output grow with the square "
    "of the log's length).",
)
@click.option(
    "--max-pose-gap",
    type=POSITIVE,
    default=0.5,
    show_default=True,
    help="Largest gap (s) between two poses to interpolate across.",
)
@on_corrupt_option
@click.option(
    "--no-copy-input",
    is_flag=True,
    help="Do not copy the input topics, MCAP metadata records and attachments.",
)
@click.option("--force", is_flag=True, help="Overwrite an existing output file.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar and no summary table.")
@click.option("--json", "as_json", is_flag=True, help="Print the run summary as JSON.")
@fail_on_option
@click.option(
    "--eval-truth",
    type=click.Path(path_type=Path),
    default=None,
    help="After the run, score it like `ratkf eval OUT --truth SOURCE` and print the table "
    "(also with --quiet; under the key eval with --json).",
)
@click.option(
    "--layout",
    "layout_path",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Also write a Foxglove layout JSON for the output (as `ratkf layout OUT -o FILE`); "
    "import it in Foxglove after opening OUT.",
)
@click.option(
    "--config",
    type=click.Path(dir_okay=False),
    is_eager=True,
    expose_value=False,
    callback=load_config_file,
    help="TOML file of option defaults (keys are flag names, e.g. init-depth = 10).",
)
def run(
    log: Path,
    output: Path,
    force: bool,
    quiet: bool,
    as_json: bool,
    eval_truth: Path | None,
    fail_on: str | None,
    layout_path: Path | None = None,
    **options: Any,
) -> None:
    """Track features in LOG, estimate their 3-D positions, write an MCAP.

    LOG is a rosbag2 directory (MCAP or sqlite3 storage), a bare .mcap, a .db3 or a
    ROS 1 .bag with camera images, CameraInfo and a pose source, or a TUM RGB-D folder
    (rgb.txt, rgb/, groundtruth.txt).

    The summary gives each method a health verdict (ok, warn, bad) computed from the run
    itself, with one line per finding naming the likely cause and the flag to change
    (README, "Can I trust this run?").
    """
    config = build_run_config(log, output, force=force, **options)
    if layout_path is not None and layout_path.exists() and not force:
        raise LogWriteError(f"{layout_path}: layout file exists (pass --force to overwrite)")
    eval_config = None
    if eval_truth is not None:
        from ratkf_cli.evaluation import EvalConfig, truth_kind

        truth_kind(eval_truth)  # a missing truth fails before the run, not after
        eval_config = EvalConfig(output_path=output, truth_path=eval_truth)
    show_progress = not quiet and not as_json and sys.stderr.isatty()
    if show_progress:
        with click.progressbar(length=1000, label="ratkf run", file=sys.stderr) as bar:
            done = [0]

            def progress(done_ns: int, total_ns: int) -> None:
                pos = min(1000, int(1000 * done_ns / total_ns))
                if pos > done[0]:
                    bar.update(pos - done[0])
                    done[0] = pos

            summary = run_pipeline(config, progress)
    else:
        summary = run_pipeline(config)
    if layout_path is not None:
        from ratkf_cli.layout import layout_for_output

        layout_for_output(output, layout_path)
    report = None
    if eval_config is not None:
        from ratkf_cli.evaluation import evaluate

        report = evaluate(eval_config)
    if as_json:
        doc = summary.to_dict()
        if layout_path is not None:
            doc["layout"] = str(layout_path)
        if report is not None:
            doc["eval"] = report.to_dict()
        click.echo(json.dumps(doc, indent=2))
    else:
        if not quiet:
            click.echo(summary_text(summary))
            if layout_path is not None:
                click.echo(f"Foxglove layout: {layout_path}")
        if report is not None:
            from ratkf_cli.cli.eval import report_text

            click.echo(("\n" if not quiet else "") + report_text(report))
    verdicts = [m.health.verdict for m in summary.methods.values()]
    if health_reached(verdicts, fail_on):
        click.echo(f"Error: health reached --fail-on {fail_on}: {', '.join(verdicts)}", err=True)
        click.get_current_context().exit(FAIL_ON_EXIT_CODE)


#: Options of ``run`` that describe the job (shared with ``ratkf batch``), not the terminal.
JOB_OPTION_NAMES = (
    "methods",
    "init_depth",
    "init_depth_sigma",
    "pixel_sigma",
    "tracker_drift",
    "residual_scaling",
    "drift_consider",
    "misfit_scaling",
    "misfit_weighting",
    "camera_topic",
    "pose_topic",
    "pose_tf",
    "pose_sigma",
    "intrinsics",
    "extrinsics",
    "max_features",
    "tracker",
    "reidentify",
    "map_every",
    "max_pose_gap",
    "on_corrupt",
    "no_copy_input",
)


def build_run_config(
    log: Path,
    output: Path,
    *,
    force: bool,
    methods: tuple[str, ...],
    init_depth: float,
    init_depth_sigma: float | None,
    pixel_sigma: float,
    tracker_drift: float = 0.2,
    residual_scaling: bool = True,
    drift_consider: bool = True,
    misfit_scaling: bool = True,
    misfit_weighting: bool = False,
    camera_topic: str | None,
    pose_topic: str | None,
    pose_tf: str | None = None,
    pose_sigma: str | None = None,
    intrinsics: Path | None = None,
    extrinsics: str | None,
    max_features: int,
    map_every: int | None,
    tracker: str = "auto",
    reidentify: int = 0,
    max_pose_gap: float,
    no_copy_input: bool,
    on_corrupt: str = "stop",
) -> RunConfig:
    """The frozen run configuration from parsed command-line options (see ``ratkf run``)."""
    return RunConfig(
        input_path=log,
        output_path=output,
        methods=tuple(methods) or ("rational",),
        filter=FilterParams(
            init_depth_m=init_depth,
            init_depth_sigma_m=init_depth_sigma if init_depth_sigma is not None else init_depth / 2,
            pixel_sigma_px=pixel_sigma,
            tracker_drift_px=tracker_drift,
            residual_scaling=residual_scaling,
            drift_consider=drift_consider,
            misfit_scaling=misfit_scaling,
            misfit_weighting=misfit_weighting,
        ),
        tracker=dataclasses.replace(
            tracker_for_budget(max_features, kind=tracker), reidentify_images=reidentify
        ),
        camera_topic=camera_topic,
        pose_topic=pose_topic,
        extrinsics=parse_extrinsics(extrinsics) if extrinsics is not None else None,
        map_every=map_every,
        copy_input=not no_copy_input,
        force=force,
        max_pose_gap_s=max_pose_gap,
        pose_sigma=parse_pose_sigma(pose_sigma) if pose_sigma is not None else None,
        pose_tf=parse_pose_tf(pose_tf) if pose_tf is not None else None,
        intrinsics_path=intrinsics,
        on_corrupt=on_corrupt,
    )


def summary_text(summary: RunSummary) -> str:
    """The end-of-run report: inputs, warnings, the per-method table with each method's
    health verdict and findings, skipped messages."""
    lines = [f"{summary.input_path} -> {summary.output_path}"]
    if summary.topics is not None:
        t = summary.topics
        info = t.camera_info_topic or "(--intrinsics)"
        pose = f"{t.pose_topic} {':'.join(t.pose_tf)}" if t.pose_tf else t.pose_topic
        lines.append(f"camera {t.image_topic}  info {info}  pose {pose}")
    lines.append(
        f"images {summary.images_processed}/{summary.images_total} processed, "
        f"{summary.messages_copied} messages copied, {summary.elapsed_s:.1f} s"
    )
    if summary.tracker:
        lines.append(f"tracker {summary.tracker_reason or summary.tracker}")
    lines.append(
        f"input records copied: {summary.metadata_copied} metadata, "
        f"{summary.attachments_copied} attachments"
    )
    for w in summary.warnings:  # before the table, where they are read
        lines.append(f"warning: {w}")
    rows = [
        (
            m.method,
            m.landmarks,
            m.updates,
            m.corrected,
            m.rejected,
            m.diverged,
            m.mean_r,
            m.health.verdict,
        )
        for m in summary.methods.values()
    ]
    lines.append("")
    header = ("method", "landmarks", "updates", "corrected", "rejected", "diverged", "mean r")
    lines.append(format_table((*header, "health"), rows))
    for m in summary.methods.values():
        for f in m.health.findings:
            lines.append(f"  {m.method} {f.level} {f.code}: {f.message}")
    if summary.skipped:
        lines.append("")
        lines.append("skipped:")
        for reason, count in sorted(summary.skipped.items()):
            lines.append(f"  {reason}: {count} (first: {summary.first_skip.get(reason, '')})")
    return "\n".join(lines)
