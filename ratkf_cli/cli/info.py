"""``ratkf info``: what a log holds and what ``ratkf run`` would use."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ratkf_cli.cli.table import format_table
from ratkf_cli.logio.info import LogInfo, describe_log

__all__ = ["info"]


@click.command(
    epilog="""\b
Examples:
  ratkf info sample_logs/corridor.mcap
  ratkf info my_bag_dir --json | jq .topics
"""
)
@click.argument("log", type=click.Path(path_type=Path))
@click.option("--camera-topic", default=None, help="Image topic run would be given.")
@click.option("--pose-topic", default=None, help="Pose topic run would be given.")
@click.option("--json", "as_json", is_flag=True, help="Print the description as JSON.")
def info(log: Path, camera_topic: str | None, pose_topic: str | None, as_json: bool) -> None:
    """Describe LOG: topics, types, counts, rates, duration, and the run's topic choice."""
    described = describe_log(log, camera_topic=camera_topic, pose_topic=pose_topic)
    if as_json:
        click.echo(json.dumps(described.to_dict(), indent=2))
        return
    click.echo(info_text(described))


def info_text(d: LogInfo) -> str:
    """Human-readable description of a log."""
    lines = [
        f"{d.path}",
        f"container {d.container}, {d.message_count} messages, {d.duration_s:.3f} s",
        "",
        format_table(
            ("topic", "type", "count", "rate Hz"),
            [(t.topic, t.msgtype, t.count, t.rate_hz) for t in d.topics],
        ),
        "",
    ]
    if d.selection is not None:
        s = d.selection
        lines.append(
            f"run would use: camera {s.image_topic}, CameraInfo {s.camera_info_topic}, "
            f"pose {s.pose_topic}, tf_static {', '.join(s.tf_static_topics) or 'none'}"
        )
    else:
        lines.append(f"run cannot use this log as it is: {d.selection_problem}")
    return "\n".join(lines)
