"""``ratkf convert``: copy any log into one MCAP file, keeping encodings and schemas."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ratkf_cli.cli.options import on_corrupt_option
from ratkf_cli.cli.table import format_table
from ratkf_cli.logio.convert import ConvertConfig, ConvertSummary
from ratkf_cli.logio.convert import convert as run_convert

__all__ = ["convert"]


@click.command(
    epilog="""\b
Examples:
  ratkf convert robot.bag robot.mcap
  ratkf convert bag_dir cut.mcap --topic /camera/image_raw --topic /odom --start 10 --end 40
  ratkf convert damaged.mcap recovered.mcap --on-corrupt skip
  ratkf convert rgbd_dataset_freiburg1_desk desk.mcap    # a TUM RGB-D folder
"""
)
@click.argument("log", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--topic", "topics", multiple=True, help="Copy only this topic; repeat for several.")
@click.option(
    "--start",
    type=click.FloatRange(min=0),
    default=None,
    help="Skip messages before this many seconds after the log's first message.",
)
@click.option(
    "--end",
    type=click.FloatRange(min=0),
    default=None,
    help="Skip messages after this many seconds after the log's first message.",
)
@on_corrupt_option
@click.option("--force", is_flag=True, help="Overwrite an existing OUT.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def convert(
    log: Path,
    out: Path,
    topics: tuple[str, ...],
    start: float | None,
    end: float | None,
    on_corrupt: str,
    force: bool,
    as_json: bool,
) -> None:
    """Copy LOG (any log ratkf reads) into the MCAP file OUT, losslessly.

    Messages keep their bytes and channels their schemas and encodings (a ROS 1 bag
    gives a ros1-profile MCAP); every MCAP metadata record and attachment is copied
    (--topic, --start and --end select messages only); zstd chunks; written to
    OUT.partial, then renamed. With --on-corrupt skip a damaged MCAP is copied as far as
    it is readable, and the summary lists what was lost.
    """
    config = ConvertConfig(log, out, tuple(topics), start, end, force, on_corrupt)
    summary = run_convert(config)
    if as_json:
        click.echo(json.dumps(summary.to_dict(), indent=2))
        return
    click.echo(summary_text(summary))


def summary_text(summary: ConvertSummary) -> str:
    """The end-of-convert report: messages and bytes per topic, attachments and metadata
    records copied, and a line for each loss of a damaged input."""
    lines = [
        f"{summary.input_path} -> {summary.output_path} "
        f"(profile {summary.profile or 'none'}, {summary.messages} messages, "
        f"{summary.attachments} attachments, {summary.metadata} metadata records)",
        "",
        format_table(
            ("topic", "type", "encoding", "messages", "bytes"),
            [(t.topic, t.msgtype, t.message_encoding, t.messages, t.bytes) for t in summary.topics],
        ),
    ]
    lines += [f"lost ({loss.reason}): {loss.detail}" for loss in summary.losses]
    return "\n".join(lines)
