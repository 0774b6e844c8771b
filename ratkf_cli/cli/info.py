"""``ratkf info``: what a log holds and what ``ratkf run`` would use."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ratkf_cli.cli.options import on_corrupt_option
from ratkf_cli.cli.table import format_table
from ratkf_cli.config import parse_pose_tf
from ratkf_cli.logio.info import LogInfo, describe_log

__all__ = ["info", "info_text"]


@click.command(
    epilog="""\b
Examples:
  ratkf info sample_logs/corridor.mcap
  ratkf info my_bag_dir --json | jq .topics
  ratkf info robot.bag --pose-tf odom:base_link
  ratkf info damaged.mcap --on-corrupt skip
"""
)
@click.argument("log", type=click.Path(path_type=Path))
@click.option("--camera-topic", default=None, help="Image topic run would be given.")
@click.option("--pose-topic", default=None, help="Pose topic run would be given.")
@click.option(
    "--pose-tf", default=None, metavar="PARENT:CHILD", help="tf frame pair run would be given."
)
@click.option(
    "--intrinsics",
    is_flag=True,
    help="Show the pairing run would use with --intrinsics (no CameraInfo needed).",
)
@on_corrupt_option
@click.option("--json", "as_json", is_flag=True, help="Print the description as JSON.")
def info(
    log: Path,
    camera_topic: str | None,
    pose_topic: str | None,
    pose_tf: str | None,
    intrinsics: bool,
    on_corrupt: str,
    as_json: bool,
) -> None:
    """Describe LOG: container, profile, encodings, duration, every topic with type, count
    and rate, CameraInfo, the tf tree, the MCAP metadata records and attachments, and the
    camera/pose pairing run would use."""
    described = describe_log(
        log,
        camera_topic=camera_topic,
        pose_topic=pose_topic,
        pose_tf=parse_pose_tf(pose_tf) if pose_tf is not None else None,
        need_camera_info=not intrinsics,
        on_corrupt=on_corrupt,
    )
    if as_json:
        click.echo(json.dumps(described.to_dict(), indent=2))
        return
    click.echo(info_text(described))


def info_text(d: LogInfo) -> str:
    """Human-readable description of a log."""
    profile = f", profile {d.profile}" if d.profile else ""
    lines = [
        f"{d.path}",
        f"container {d.container}{profile}, encodings {', '.join(d.encodings) or 'none'}, "
        f"{d.message_count} messages, {d.duration_s:.3f} s",
        "",
        format_table(
            ("topic", "type", "count", "rate Hz"),
            [
                (t.topic, t.msgtype, t.count, "-" if t.rate_hz is None else t.rate_hz)
                for t in d.topics
            ],
        ),
        "",
    ]
    for c in d.camera_infos:
        lines.append(
            f"camera info {c.topic}: {c.width}x{c.height} {c.model} fx {c.fx:.2f} fy {c.fy:.2f} "
            f"cx {c.cx:.2f} cy {c.cy:.2f} frame {c.frame_id or '(none)'}"
        )
    if d.tf_links:
        lines.append("tf tree:")
        for link in d.tf_links:
            kind = "static" if link.static else f"dynamic x{link.count}"
            lines.append(f"  {link.parent} -> {link.child} ({kind}, {link.topic})")
    if d.camera_infos or d.tf_links:
        lines.append("")
    if d.metadata:
        lines.append("metadata records:")
        for m in d.metadata:
            lines.append(f"  {m.name} ({len(m.keys)} key{'' if len(m.keys) == 1 else 's'})")
    if d.attachments:
        lines.append("attachments:")
        for a in d.attachments:
            lines.append(
                f"  {a.name} ({a.media_type or 'no media type'}, {a.size} bytes, "
                f"log time {a.log_time_ns / 1e9:.3f} s)"
            )
    if d.metadata or d.attachments:
        lines.append("")
    if d.selection is not None:
        s = d.selection
        pose = f"{s.pose_topic} frames {':'.join(s.pose_tf)}" if s.pose_tf else s.pose_topic
        lines.append(
            f"run would use: camera {s.image_topic}, CameraInfo "
            f"{s.camera_info_topic or '(from --intrinsics)'}, pose {pose}, "
            f"tf_static {', '.join(s.tf_static_topics) or 'none'}"
        )
    else:
        lines.append(f"run cannot use this log as it is: {d.selection_problem}")
    for w in d.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)
