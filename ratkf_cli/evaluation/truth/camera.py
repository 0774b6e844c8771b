"""The camera of a truth log: its image topics and the CameraInfo of the camera."""

from __future__ import annotations

import posixpath
from pathlib import Path

from ratkf_cli.errors import RatkfError
from ratkf_cli.evaluation.errors import TruthSourceError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.topics import is_output_topic

__all__ = [
    "CAMERA_INFO_TYPE",
    "COMPRESSED_TYPE",
    "IMAGE_TYPE",
    "camera_model_from_log",
    "colour_topic",
    "nearest_info",
]

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"


def nearest_info(topic: str, infos: list[str]) -> str | None:
    """The CameraInfo topic of the deepest namespace containing ``topic``."""
    best, best_len = None, -1
    for info in infos:
        ns = posixpath.dirname(info).rstrip("/") + "/"
        if topic.startswith(ns) and len(ns) > best_len:
            best, best_len = info, len(ns)
    if best is None and len(infos) == 1:
        return infos[0]
    return best


def colour_topic(path: Path, images: list[str], camera_topic: str | None) -> str:
    """The camera (colour) topic: ``camera_topic`` if given, else the only image topic."""
    if camera_topic is not None:
        return camera_topic
    if len(images) != 1:
        raise TruthSourceError(
            f"{path}: cannot tell the camera topic among {', '.join(images) or 'no images'} "
            "(the run's --camera-topic is not recorded)"
        )
    return images[0]


def camera_model_from_log(path: Path, camera_topic: str | None = None) -> CameraModel:
    """The camera model of a log: the first CameraInfo of the camera's namespace.

    Raises:
        TruthSourceError: unreadable log, no camera or no CameraInfo.
    """
    from ratkf_cli.logio import adapters
    from ratkf_cli.logio.reader import open_log

    try:
        with open_log(path) as log:
            topics = [t for t in log.topics() if t.count > 0 and not is_output_topic(t.topic)]
            images = [t.topic for t in topics if t.msgtype in (IMAGE_TYPE, COMPRESSED_TYPE)]
            images = [t for t in images if "depth" not in t.lower()]
            infos = [t.topic for t in topics if t.msgtype == CAMERA_INFO_TYPE]
            info = nearest_info(colour_topic(path, images, camera_topic), infos)
            if info is None:
                raise TruthSourceError(f"{path}: no CameraInfo topic for the camera")
            for raw in log.messages([info]):
                return adapters.camera_model_from_info(log.decode(raw))
    except TruthSourceError:
        raise
    except RatkfError as err:
        raise TruthSourceError(f"{path}: {err}") from err
    raise TruthSourceError(f"{path}: CameraInfo topic {info} has no message")
