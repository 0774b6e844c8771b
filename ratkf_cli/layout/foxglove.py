"""A Foxglove Studio layout for a ratkf output (the JSON of "Import/Export layout").

The panels (Foxglove 1.48 panel types and config keys):

- ``3D``: the world frame, following the camera's position (``followTf`` = camera optical
  frame, ``follow-position``), every method's per-method 3-D topics styled by
  :data:`METHOD_3D_TOPICS` (the first method shown, the others listed but hidden: their
  maps lie on top of each other), the camera frustum from CameraInfo, the camera pose;
- ``ImageViewPanel``: the camera topic with ``/ratkf/tracks``;
- three ``Plot`` panels, one per :data:`PLOTTED_FIELDS` entry (mean NIS, corrected and
  rejected updates per image), one line per method;
- ``DiagnosticSummary`` of ``/diagnostics`` and ``RawMessages`` of the first method's
  ``FrameDiagnostics``.

Only channels present in the output are referred to (:mod:`ratkf_cli.layout.channels`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ratkf_cli.atomic import write_atomic
from ratkf_cli.errors import LogWriteError
from ratkf_cli.layout.channels import OutputChannels
from ratkf_cli.topics import CAMERA_POSE_TOPIC, DIAGNOSTICS_TOPIC, TRACKS_TOPIC

__all__ = [
    "CLOUD_DECAY_TIME_S",
    "METHOD_3D_TOPICS",
    "PLOTTED_FIELDS",
    "build_layout",
    "write_layout",
]

#: Seconds a cloud message stays drawn in the 3-D panel: the map accumulates.
CLOUD_DECAY_TIME_S = 1e9

#: 3-D panel settings of each ``/ratkf/<m>/<leaf>`` topic, by leaf; ``visible`` is set per
#: method. A new per-method topic to draw needs one entry here (other PointCloud2 and
#: MarkerArray leaves get :data:`_DEFAULT_3D` settings anyway).
METHOD_3D_TOPICS: dict[str, dict[str, Any]] = {
    # colours packed in the cloud (status colour, faded until converged); each cloud
    # message holds the landmarks retired at its image (and the last one those still
    # tracked), so the panel keeps them all: a decay time longer than any log, in s
    "cloud": {
        "pointSize": 4,
        "pointShape": "circle",
        "colorMode": "rgba",
        "colorField": "rgba",
        "decayTime": CLOUD_DECAY_TIME_S,
    },
    # every landmark so far, at images 1, 2, 4, 8, ... and the last: what a seek shows
    # (Foxglove does not replay the accumulated clouds before the time it seeks to)
    "map_cloud": {
        "pointSize": 3,
        "pointShape": "circle",
        "colorMode": "rgba",
        "colorField": "rgba",
        "decayTime": 0,
    },
    "ellipsoids": {},
}

_DEFAULT_3D: dict[str, dict[str, Any]] = {
    "sensor_msgs/msg/PointCloud2": {"pointSize": 4, "pointShape": "circle"},
    "visualization_msgs/msg/MarkerArray": {},
}

#: ``(FrameDiagnostics field, plot title)`` of the Plot panels.
PLOTTED_FIELDS: tuple[tuple[str, str], ...] = (
    ("mean_nis", "Mean NIS per image"),
    ("corrected", "Corrected updates per image"),
    ("rejected", "Rejected updates per image"),
)

_GRID = {
    "visible": True,
    "frameLocked": True,
    "label": "Grid",
    "instanceId": "ratkf-grid",
    "layerId": "foxglove.Grid",
    "size": 40,
    "divisions": 40,
    "lineWidth": 1,
    "color": "#248eff40",
    "position": [0, 0, 0],
    "rotation": [0, 0, 0],
    "order": 1,
}


def _three_d(ch: OutputChannels) -> dict[str, Any]:
    topics: dict[str, dict[str, Any]] = {}
    for i, method in enumerate(ch.methods):
        for leaf, (topic, msgtype) in sorted(ch.method_topics[method].items()):
            style = METHOD_3D_TOPICS.get(leaf, _DEFAULT_3D.get(msgtype))
            if style is not None:
                topics[topic] = {"visible": i == 0, **style}
    if CAMERA_POSE_TOPIC in ch.topics:
        topics[CAMERA_POSE_TOPIC] = {
            "visible": True,
            "type": "arrow",
            "arrowScale": [1.0, 0.15, 0.15],
            "color": "#ff6a00ff",
        }
    if ch.camera_info_topic is not None:
        topics[ch.camera_info_topic] = {
            "visible": True,
            "distance": 1.5,
            "width": 0.04,
            "color": "#ff6a00ff",
        }
    return {
        "cameraState": {
            "distance": 15,
            "perspective": True,
            "phi": 25,
            "thetaOffset": 45,
            "targetOffset": [0, 0, 0],
            "target": [0, 0, 0],
            "targetOrientation": [0, 0, 0, 1],
            "fovy": 45,
            "near": 0.01,
            "far": 5000,
        },
        "followMode": "follow-position",
        "followTf": ch.camera_frame,
        "scene": {"enableStats": False, "transforms": {"showLabel": False, "axisScale": 0.5}},
        "transforms": {},
        "topics": topics,
        "layers": {"ratkf-grid": _GRID},
        "publish": {
            "type": "point",
            "poseTopic": "/move_base_simple/goal",
            "pointTopic": "/clicked_point",
            "poseEstimateTopic": "/initialpose",
            "poseEstimateXDeviation": 0.5,
            "poseEstimateYDeviation": 0.5,
            "poseEstimateThetaDeviation": 0.26179939,
        },
        "imageMode": {},
    }


def _image(ch: OutputChannels) -> dict[str, Any]:
    markers = [TRACKS_TOPIC] if TRACKS_TOPIC in ch.topics else []
    return {
        "cameraTopic": ch.image_topic or "",
        "enabledMarkerTopics": markers,
        "mode": "fit",
        "pan": {"x": 0, "y": 0},
        "rotation": 0,
        "synchronize": False,
        "transformMarkers": False,
        "zoom": 1,
    }


def _plot(ch: OutputChannels, field: str, title: str) -> dict[str, Any]:
    paths = []
    for method in ch.methods:
        diag = ch.method_topics[method].get("diagnostics")
        if diag is not None:
            paths.append(
                {
                    "value": f"{diag[0]}.{field}",
                    "enabled": True,
                    "timestampMethod": "receiveTime",
                    "label": method,
                }
            )
    return {
        "title": title,
        "paths": paths,
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "showLegend": True,
        "legendDisplay": "floating",
        "showPlotValuesInLegend": False,
        "isSynced": True,
        "xAxisVal": "timestamp",
    }


def _split(first: Any, second: Any, direction: str, percent: float) -> dict[str, Any]:
    return {"first": first, "second": second, "direction": direction, "splitPercentage": percent}


def build_layout(ch: OutputChannels) -> dict[str, Any]:
    """The layout of the output described by ``ch`` (a JSON-ready dict: ``configById``,
    ``layout``, ``globalVariables``, ``userNodes``, ``playbackConfig``)."""
    config: dict[str, Any] = {"3D!ratkf-3d": _three_d(ch)}
    right: list[str] = []
    if ch.image_topic is not None:
        config["ImageViewPanel!ratkf-image"] = _image(ch)
        right.append("ImageViewPanel!ratkf-image")
    plots = []
    for i, (field, title) in enumerate(PLOTTED_FIELDS):
        plots.append(f"Plot!ratkf-plot-{i}")
        config[plots[-1]] = _plot(ch, field, title)
    config["DiagnosticSummary!ratkf-diag"] = {
        "minLevel": 0,
        "pinnedIds": [],
        "hardwareIdFilter": "",
        "topicToRender": DIAGNOSTICS_TOPIC,
        "sortByLevel": True,
    }
    first_diag = ch.method_topics[ch.methods[0]].get("diagnostics") if ch.methods else None
    config["RawMessages!ratkf-raw"] = {
        "topicPath": first_diag[0] if first_diag else DIAGNOSTICS_TOPIC,
        "diffEnabled": False,
        "diffMethod": "custom",
        "diffTopicPath": "",
        "showFullMessageForDiff": False,
    }
    plot_row = _split(plots[0], _split(plots[1], plots[2], "row", 50), "row", 33.3)
    diag_row = _split("DiagnosticSummary!ratkf-diag", "RawMessages!ratkf-raw", "row", 45)
    bottom = _split(plot_row, diag_row, "column", 55)
    side = _split(right[0], bottom, "column", 42) if right else bottom
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": _split("3D!ratkf-3d", side, "row", 50),
    }


def write_layout(layout: dict[str, Any], path: Path) -> None:
    """Write ``layout`` as indented JSON to ``path`` (via ``path.partial``, then renamed).

    Raises:
        LogWriteError: the file cannot be written.
    """
    try:
        write_atomic(path, json.dumps(layout, indent=2) + "\n")
    except OSError as err:
        raise LogWriteError(f"{path}: cannot write the layout ({err.strerror or err})") from err
