"""Choose the camera, CameraInfo and pose topics of a log."""

from __future__ import annotations

import posixpath
from collections.abc import Sequence
from dataclasses import dataclass

from ratkf_cli.errors import MissingInputError
from ratkf_cli.logio.adapters import CAMERA_INFO_TYPES, IMAGE_TYPES, POSE_TYPES, TF_TYPES
from ratkf_cli.logio.records import TopicInfo
from ratkf_cli.topics import is_output_topic

__all__ = [
    "TopicSelection",
    "dynamic_tf_topics",
    "is_static_tf_topic",
    "select_topics",
]


@dataclass(frozen=True, slots=True)
class TopicSelection:
    """The topics a run reads.

    Attributes:
        image_topic: camera image topic (Image, CompressedImage, Foxglove images).
        camera_info_topic: CameraInfo topic paired with the camera, or ``None`` when the
            intrinsics come from a file (``--intrinsics``).
        pose_topic: pose source (Odometry, PoseStamped, PoseWithCovarianceStamped,
            TransformStamped, Foxglove PoseInFrame), or the dynamic ``/tf`` topic when the
            pose is a tf frame pair.
        tf_static_topics: ``/tf_static`` topics, possibly empty.
        pose_tf: ``(parent, child)`` frame pair walked on dynamic ``/tf`` (``--pose-tf``),
            or ``None`` for a pose topic.
    """

    image_topic: str
    camera_info_topic: str | None
    pose_topic: str
    tf_static_topics: tuple[str, ...]
    pose_tf: tuple[str, str] | None = None

    @property
    def all_topics(self) -> tuple[str, ...]:
        """Every selected topic."""
        info = (self.camera_info_topic,) if self.camera_info_topic else ()
        return (self.image_topic, *info, self.pose_topic, *self.tf_static_topics)


def is_static_tf_topic(topic: TopicInfo) -> bool:
    """A tf topic whose name ends in ``tf_static``."""
    return topic.msgtype in TF_TYPES and topic.topic.rstrip("/").endswith("tf_static")


def dynamic_tf_topics(topics: Sequence[TopicInfo]) -> list[TopicInfo]:
    """tf topics (``TFMessage``, Foxglove ``FrameTransform(s)``) that are not static."""
    return [t for t in topics if t.msgtype in TF_TYPES and not is_static_tf_topic(t)]


def _names(topics: Sequence[TopicInfo]) -> str:
    return ", ".join(t.topic for t in topics) or "none"


def _is_depth_topic(topic: str) -> bool:
    """REP 118 depth images live under a ``depth`` namespace (``/camera/depth/image_raw``)."""
    return any("depth" in part for part in topic.lower().split("/"))


def _without_depth(images: list[TopicInfo]) -> list[TopicInfo]:
    """Drop depth image topics from the camera candidates when a non-depth one exists."""
    colour = [t for t in images if not _is_depth_topic(t.topic)]
    return colour if colour else images


def _pick(
    kind: str,
    candidates: list[TopicInfo],
    requested: str | None,
    flag: str,
    path: str,
    all_topics: Sequence[TopicInfo],
) -> TopicInfo:
    if requested is not None:
        for t in candidates:
            if t.topic == requested:
                return t
        present = [t for t in all_topics if t.topic == requested]
        if present and kind == "pose" and _unstamped(present[0].msgtype):
            raise MissingInputError(
                f"{path}: {flag} {requested!r} has type {present[0].msgtype}, which has no "
                "header and so no timestamp to match the images with; record a stamped pose "
                "(Odometry, PoseStamped, PoseWithCovarianceStamped, TransformStamped, "
                "foxglove.PoseInFrame) or give the pose on /tf with --pose-tf PARENT:CHILD"
            )
        if present:
            raise MissingInputError(
                f"{path}: {flag} {requested!r} has type {present[0].msgtype}, not a {kind} "
                f"(candidates: {_names(candidates)})"
            )
        raise MissingInputError(
            f"{path}: {flag} {requested!r} is not in the log ({kind} topics: {_names(candidates)})"
        )
    if not candidates:
        raise MissingInputError(
            f"{path}: no {kind} topic in the log (topics: {_names(all_topics)})"
        )
    if len(candidates) > 1:
        raise MissingInputError(
            f"{path}: several {kind} topics ({_names(candidates)}); choose one with {flag}"
        )
    return candidates[0]


#: pose-like types without a header (no stamp): named in the error when one is chosen
_UNSTAMPED_POSES = frozenset(
    {
        "geometry_msgs/Pose",
        "geometry_msgs/PoseWithCovariance",
        "geometry_msgs/Transform",
        "geometry_msgs/Point",
        "geometry_msgs/Quaternion",
        "foxglove.Pose",
    }
)


def _unstamped(msgtype: str) -> bool:
    return msgtype.replace("/msg/", "/") in _UNSTAMPED_POSES


def _camera_info_for(image_topic: str, infos: list[TopicInfo]) -> TopicInfo | None:
    """The CameraInfo topic of the camera namespace nearest to ``image_topic``."""
    if len(infos) == 1:
        return infos[0]
    best: TopicInfo | None = None
    best_len = -1
    for info in infos:
        ns = posixpath.dirname(info.topic).rstrip("/") + "/"
        if image_topic.startswith(ns) and len(ns) > best_len:
            best, best_len = info, len(ns)
    return best


def select_topics(
    topics: Sequence[TopicInfo],
    path: str,
    camera_topic: str | None = None,
    pose_topic: str | None = None,
    *,
    need_camera_info: bool = True,
    pose_tf: tuple[str, str] | None = None,
) -> TopicSelection:
    """Pick the topics of a run, automatically when the log has one camera and one pose source.

    Args:
        topics: the log's topics.
        path: log path, for messages.
        camera_topic: image topic chosen by the user (``--camera-topic``), or ``None``.
        pose_topic: pose topic chosen by the user (``--pose-topic``), or ``None``; with
            ``pose_tf``, the dynamic tf topic to walk (default: the only one).
        need_camera_info: False when the intrinsics come from a file (``--intrinsics``).
        pose_tf: ``(parent, child)`` frames on dynamic ``/tf`` (``--pose-tf``) instead of a
            pose topic.

    Raises:
        MissingInputError: a needed input is absent or ambiguous; the message names the
            candidates and the flag that chooses.
    """
    # topics that ratkf itself wrote (an output replayed as input) are never candidates
    usable = [t for t in topics if t.count > 0 and not is_output_topic(t.topic)]
    images = [t for t in usable if t.msgtype in IMAGE_TYPES]
    infos = [t for t in usable if t.msgtype in CAMERA_INFO_TYPES]
    poses = [t for t in usable if t.msgtype in POSE_TYPES]
    if camera_topic is None:
        images = _without_depth(images)
    image = _pick("camera image", images, camera_topic, "--camera-topic", path, topics)
    info = _camera_info_for(image.topic, infos) if need_camera_info else None
    if info is None and need_camera_info:
        if infos:
            raise MissingInputError(
                f"{path}: no CameraInfo topic in the namespace of {image.topic} "
                f"(CameraInfo topics: {_names(infos)})"
            )
        raise MissingInputError(
            f"{path}: no CameraInfo topic for camera {image.topic} (sensor_msgs/msg/CameraInfo; "
            f"or give the intrinsics with --intrinsics FILE)"
        )
    tf_static = tuple(t.topic for t in topics if is_static_tf_topic(t))
    dynamic = dynamic_tf_topics(usable)
    if pose_tf is not None:
        tf_topic = _pick("dynamic tf", dynamic, pose_topic, "--pose-topic", path, topics)
        return TopicSelection(
            image.topic, info.topic if info else None, tf_topic.topic, tf_static, pose_tf
        )
    if not poses and dynamic:
        raise MissingInputError(
            f"{path}: no pose topic in the log (topics: {_names(topics)}); dynamic tf on "
            f"{_names(dynamic)}: choose a frame pair with --pose-tf PARENT:CHILD "
            f"(e.g. --pose-tf odom:base_link)"
        )
    if pose_topic is None and len(poses) > 1:
        hint = " or a /tf frame pair with --pose-tf PARENT:CHILD" if dynamic else ""
        raise MissingInputError(
            f"{path}: several pose topics ({_names(poses)}); choose one with --pose-topic{hint}"
        )
    pose = _pick("pose", poses, pose_topic, "--pose-topic", path, topics)
    return TopicSelection(image.topic, info.topic if info else None, pose.topic, tf_static)
