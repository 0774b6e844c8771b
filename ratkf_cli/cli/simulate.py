"""``ratkf simulate``: write a synthetic log with exact ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import TypedDict

import click

from ratkf_cli.simulate import FORMATS, SCENARIOS, SimulateConfig
from ratkf_cli.simulate import simulate as run_simulation
from ratkf_cli.simulate.run import DEPTH_ENCODINGS

__all__ = ["simulate"]


_DEFAULT_WIDTH, _DEFAULT_FX = 640, 480.0


def _parse_resolution(_ctx: click.Context, _param: click.Parameter, value: str) -> tuple[int, int]:
    """``"WIDTHxHEIGHT"`` to ``(width, height)``; a usage error otherwise."""
    parts = value.lower().split("x")
    try:
        width, height = (int(p) for p in parts)
    except ValueError:
        raise click.BadParameter(f"{value!r} is not WIDTHxHEIGHT, e.g. 320x240") from None
    if not (16 <= width <= 8192 and 16 <= height <= 8192):
        raise click.BadParameter(f"{value!r}: width and height must be 16 to 8192 px")
    return width, height


class _ImageSize(TypedDict, total=False):
    """Scenario keywords of an image size: ``width``, ``height`` and ``fx``, all px."""

    width: int
    height: int
    fx: float


def _image_size(resolution: tuple[int, int]) -> _ImageSize:
    """Scenario keyword arguments of an image size (none for the default, so the files of
    a default run stay the same)."""
    width, height = resolution
    if (width, height) == (_DEFAULT_WIDTH, 480):
        return {}
    return {"width": width, "height": height, "fx": _DEFAULT_FX * width / _DEFAULT_WIDTH}


@click.command(
    "simulate",
    epilog="""\b
Example:
  ratkf simulate corridor.mcap --seconds 10 --fps 10 --seed 0
  ratkf simulate corridor_bag --format rosbag2-mcap --raw-images
  ratkf simulate rgbd.mcap --depth --depth-encoding 32FC1
  ratkf simulate hour.mcap --scenario loop --seconds 3600 --fps 10 --resolution 320x240

\b
Writes OUT and OUT.truth.json (scene rectangles, camera model, true
camera pose at every image stamp, true base pose at every odometry stamp).
Topics: /camera/image_raw/compressed (JPEG; /camera/image_raw mono8 with
--raw-images), /camera/camera_info, /odom, /tf_static.""",
)
@click.argument("out", type=click.Path(dir_okay=True, path_type=Path))
@click.option(
    "--scenario",
    type=click.Choice(sorted(SCENARIOS)),
    default="corridor",
    show_default=True,
    help="Scenario to simulate: corridor (a straight corridor, at most 14 s at the default "
    "speed) or loop (laps of a ring corridor, any duration).",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(list(FORMATS)),
    default="mcap",
    show_default=True,
    help="mcap: one MCAP file; rosbag2-mcap / db3: a rosbag2 directory.",
)
@click.option(
    "--seconds",
    type=click.FloatRange(min=0, min_open=True),
    default=10.0,
    show_default=True,
    help="Duration of the run, s.",
)
@click.option(
    "--fps",
    type=click.FloatRange(min=0, min_open=True),
    default=10.0,
    show_default=True,
    help="Camera rate, Hz (odometry runs at 50 Hz).",
)
@click.option(
    "--resolution",
    type=str,
    default="640x480",
    show_default=True,
    callback=_parse_resolution,
    help="Image size WIDTHxHEIGHT, px (the focal length scales with the width: the field "
    "of view stays the same).",
)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Seed of textures, image noise and odometry noise.",
)
@click.option(
    "--raw-images",
    is_flag=True,
    help="Write sensor_msgs/Image mono8 instead of JPEG CompressedImage.",
)
@click.option(
    "--jpeg-quality",
    type=click.IntRange(1, 100),
    default=90,
    show_default=True,
    help="JPEG quality of compressed images.",
)
@click.option(
    "--depth",
    is_flag=True,
    help="Also write a depth image topic /camera/depth/image_raw (sensor_msgs/Image, "
    "registered to the camera: same pixels, same CameraInfo; REP 118 optical-axis depth).",
)
@click.option(
    "--depth-encoding",
    type=click.Choice(list(DEPTH_ENCODINGS)),
    default="16UC1",
    show_default=True,
    help="16UC1: millimetres, 0 = nothing hit; 32FC1: metres, NaN = nothing hit.",
)
@click.option(
    "--camera-model",
    type=click.Choice(["plumb_bob", "rational_polynomial", "equidistant"]),
    default="plumb_bob",
    show_default=True,
    help="Lens model of the rendered camera (equidistant: a wide fisheye).",
)
@click.option("--force", is_flag=True, help="Overwrite OUT and its truth file if they exist.")
def simulate(
    out: Path,
    scenario: str,
    fmt: str,
    seconds: float,
    fps: float,
    resolution: tuple[int, int],
    seed: int,
    raw_images: bool,
    jpeg_quality: int,
    depth: bool,
    depth_encoding: str,
    camera_model: str,
    force: bool,
) -> None:
    """Simulate a robot log (images + odometry) with ground truth into OUT.

    The same options always give byte-identical files.
    """
    config = SimulateConfig(
        out=out,
        scenario=SCENARIOS[scenario](
            seconds=seconds, fps=fps, seed=seed, lens=camera_model, **_image_size(resolution)
        ),
        format=fmt,
        raw_images=raw_images,
        jpeg_quality=jpeg_quality,
        overwrite=force,
        depth=depth,
        depth_encoding=depth_encoding,
    )
    s = run_simulation(config)
    click.echo(
        f"wrote {s.out} ({s.format}): {s.frames} frames, {s.odometry} odometry, "
        f"{s.duration_s:.2f} s, {s.size_bytes / 1e6:.2f} MB, render {s.render_ms:.0f} ms/frame; "
        f"truth {s.truth_path}"
    )
