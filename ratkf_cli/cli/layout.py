"""``ratkf layout``: a Foxglove layout for a ratkf output."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ratkf_cli.errors import LogWriteError
from ratkf_cli.layout import layout_for_output

__all__ = ["layout"]


@click.command(
    epilog="""\b
Examples:
  ratkf layout out.mcap                  # writes out.layout.json
  ratkf layout out.mcap -o ratkf.json
  ratkf run in.mcap -o out.mcap --layout out.layout.json   # the same, at the end of a run

\b
In Foxglove: open out.mcap, then Layouts (top bar) > Import from file... > the JSON.
"""
)
@click.argument("output", type=click.Path(path_type=Path, dir_okay=False))
@click.option(
    "-o",
    "--layout-file",
    "layout_file",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Layout JSON to write. [default: OUTPUT with .layout.json]",
)
@click.option("--force", is_flag=True, help="Overwrite an existing layout file.")
@click.option("--json", "as_json", is_flag=True, help="Print what the layout holds as JSON.")
def layout(output: Path, layout_file: Path | None, force: bool, as_json: bool) -> None:
    """Write a Foxglove layout (Import/Export layout JSON) for the ratkf output OUTPUT.

    A 3-D panel in the world frame following the camera, with each method's cloud and
    ellipsoids; the camera image with /ratkf/tracks; plots of each method's mean NIS,
    corrected and rejected updates per image; /diagnostics and the raw FrameDiagnostics.
    Built from the channels OUTPUT holds."""
    target = layout_file or output.with_suffix(".layout.json")
    if target.exists() and not force:
        raise LogWriteError(f"{target}: layout file exists (pass --force to overwrite)")
    ch = layout_for_output(output, target)
    if as_json:
        summary = {
            "layout": str(target),
            "output": str(output),
            "methods": list(ch.methods),
            "image_topic": ch.image_topic,
            "world_frame": ch.world_frame,
            "camera_frame": ch.camera_frame,
        }
        click.echo(json.dumps(summary, indent=2))
        return
    click.echo(
        f"{target}: Foxglove layout for {output} (methods {', '.join(ch.methods)}; "
        f"world frame {ch.world_frame}, camera {ch.camera_frame})"
    )
