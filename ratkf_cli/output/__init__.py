"""The output log: a Foxglove-ready ROS 2 MCAP of landmarks, covariances and diagnostics.

:class:`OutputWriter` writes the topics of the output contract (``DESIGN.md``, documented
field by field in ``formats/README.md``); :func:`output_typestore` is the rosbags type
store (ROS 2 Humble plus ``formats/``) every consumer can use to decode them.
"""

from __future__ import annotations

from ratkf_cli.output.cloud import CLOUD_DTYPE
from ratkf_cli.output.conventions import split_stamp_ns
from ratkf_cli.output.diagnostics import DIVERGED_ERROR_FRACTION, DIVERGED_WARN_FRACTION
from ratkf_cli.output.ellipsoids import ELLIPSOID_SIGMAS, marker_ids
from ratkf_cli.output.typestore import PROJECT_MSGTYPES, output_typestore, schema_text
from ratkf_cli.output.writer import (
    CAMERA_POSE_TOPIC,
    DIAGNOSTICS_TOPIC,
    METADATA_NAME,
    OUTPUT_NAMESPACE,
    TF_TOPIC,
    TRACKS_TOPIC,
    FrameOutput,
    MethodFrame,
    OutputWriter,
    TrackOverlay,
    is_output_topic,
    method_topic,
)

__all__ = [
    "CAMERA_POSE_TOPIC",
    "CLOUD_DTYPE",
    "DIAGNOSTICS_TOPIC",
    "DIVERGED_ERROR_FRACTION",
    "DIVERGED_WARN_FRACTION",
    "ELLIPSOID_SIGMAS",
    "METADATA_NAME",
    "OUTPUT_NAMESPACE",
    "PROJECT_MSGTYPES",
    "TF_TOPIC",
    "TRACKS_TOPIC",
    "FrameOutput",
    "MethodFrame",
    "OutputWriter",
    "TrackOverlay",
    "is_output_topic",
    "marker_ids",
    "method_topic",
    "output_typestore",
    "schema_text",
    "split_stamp_ns",
]
