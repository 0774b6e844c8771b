"""Foxglove layouts for ratkf outputs (``ratkf layout``, ``ratkf run --layout``)."""

from __future__ import annotations

from pathlib import Path

from ratkf_cli.layout.channels import OutputChannels, read_output_channels
from ratkf_cli.layout.foxglove import METHOD_3D_TOPICS, PLOTTED_FIELDS, build_layout, write_layout

__all__ = [
    "METHOD_3D_TOPICS",
    "PLOTTED_FIELDS",
    "OutputChannels",
    "build_layout",
    "layout_for_output",
    "read_output_channels",
    "write_layout",
]


def layout_for_output(output: Path, layout_path: Path) -> OutputChannels:
    """Write the Foxglove layout of the ratkf output ``output`` to ``layout_path``.

    Returns:
        What the layout was built from.

    Raises:
        LogReadError: ``output`` is not a readable ratkf output.
        LogWriteError: the layout cannot be written.
    """
    channels = read_output_channels(output)
    write_layout(build_layout(channels), layout_path)
    return channels
