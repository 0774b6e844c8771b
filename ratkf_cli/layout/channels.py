"""What a ratkf output holds, as a layout needs it: topics per method, camera, frames.

Read from the output MCAP itself (its channels, and the first message of a few topics),
so a layout always matches the file: a method run, or a topic added by a later ratkf,
appears without any list kept in step here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ratkf_cli.errors import MissingInputError
from ratkf_cli.logio.reader import open_log
from ratkf_cli.logio.records import TopicInfo
from ratkf_cli.topics import CAMERA_POSE_TOPIC, DIAGNOSTICS_TOPIC, split_method_topic, status_method

__all__ = ["OutputChannels", "read_output_channels"]

_IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
_CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
_FRAME_DIAGNOSTICS = "ratkf_msgs/msg/FrameDiagnostics"


@dataclass(frozen=True)
class OutputChannels:
    """The parts of a ratkf output a Foxglove layout refers to.

    Attributes:
        path: the output MCAP.
        methods: method names in the run's order (the ``ratkf/<m>`` statuses of
            ``/diagnostics``, else sorted).
        method_topics: per method, ``leaf -> (topic, msgtype)`` of every
            ``/ratkf/<m>/<leaf>`` channel.
        image_topic: the camera topic the run used (``None`` when not copied).
        camera_info_topic: a CameraInfo topic (``None`` when not copied).
        world_frame: the world (pose) frame, ``header.frame_id`` of ``/ratkf/camera_pose``.
        camera_frame: the camera optical frame (``header.frame_id`` of the diagnostics).
        topics: every ``topic -> msgtype`` of the file.
    """

    path: Path
    methods: tuple[str, ...]
    method_topics: dict[str, dict[str, tuple[str, str]]]
    image_topic: str | None
    camera_info_topic: str | None
    world_frame: str
    camera_frame: str
    topics: dict[str, str] = field(default_factory=dict)


def _method_topics(topics: list[TopicInfo]) -> dict[str, dict[str, tuple[str, str]]]:
    out: dict[str, dict[str, tuple[str, str]]] = {}
    for t in topics:
        parts = split_method_topic(t.topic)
        if parts is not None:
            out.setdefault(parts[0], {})[parts[1]] = (t.topic, t.msgtype)
    # a method is a namespace holding FrameDiagnostics (tracks/camera_pose are not methods)
    return {
        m: leaves
        for m, leaves in out.items()
        if any(msgtype == _FRAME_DIAGNOSTICS for _, msgtype in leaves.values())
    }


def read_output_channels(path: Path) -> OutputChannels:
    """Describe the ratkf output ``path`` for a layout.

    Reads the MCAP summary and the first message of ``/ratkf/camera_pose``,
    ``/diagnostics`` and one ``/ratkf/<m>/diagnostics``.

    Raises:
        LogReadError: ``path`` is not a readable log.
        MissingInputError: it is not a ratkf output (no ``/ratkf/<m>/diagnostics``).
    """
    with open_log(path) as log:
        topics = log.topics()
        by_method = _method_topics(topics)
        if not by_method:
            raise MissingInputError(
                f"{path}: not a ratkf output (no /ratkf/<method>/diagnostics topic; "
                f"topics: {', '.join(t.topic for t in topics) or 'none'})"
            )
        first_diag = by_method[sorted(by_method)[0]]
        diag_topic = next(tp for tp, mt in first_diag.values() if mt == _FRAME_DIAGNOSTICS)
        wanted = {diag_topic, CAMERA_POSE_TOPIC, DIAGNOSTICS_TOPIC}
        first: dict[str, object] = {}
        for raw in log.messages(sorted(wanted & {t.topic for t in topics})):
            if raw.topic not in first:
                first[raw.topic] = log.decode(raw)
            if len(first) == len(wanted & {t.topic for t in topics}):
                break
    camera_frame = str(getattr(getattr(first.get(diag_topic), "header", None), "frame_id", ""))
    pose = first.get(CAMERA_POSE_TOPIC)
    world_frame = str(pose.header.frame_id) if pose is not None else ""  # type: ignore[attr-defined]
    order, image_topic = _from_diagnostics(first.get(DIAGNOSTICS_TOPIC))
    methods = tuple(m for m in order if m in by_method) + tuple(
        sorted(m for m in by_method if m not in order)
    )
    types = {t.topic: t.msgtype for t in topics}
    if image_topic not in types:
        image_topic = next((t.topic for t in topics if t.msgtype in _IMAGE_TYPES), None)
    infos = [t.topic for t in topics if t.msgtype == _CAMERA_INFO]
    return OutputChannels(
        path=path,
        methods=methods,
        method_topics=by_method,
        image_topic=image_topic,
        camera_info_topic=_closest(image_topic, infos),
        world_frame=world_frame.lstrip("/") or "world",
        camera_frame=camera_frame.lstrip("/") or "camera",
        topics=types,
    )


def _from_diagnostics(msg: object) -> tuple[list[str], str | None]:
    """Method order and image topic from the ``ratkf/<m>`` statuses of ``/diagnostics``."""
    order: list[str] = []
    image_topic = None
    for status in getattr(msg, "status", []) or []:
        method = status_method(str(status.name))
        if method is None:
            continue
        order.append(method)
        for kv in status.values:
            if kv.key == "image_topic" and image_topic is None:
                image_topic = str(kv.value)
    return order, image_topic


def _closest(image_topic: str | None, candidates: list[str]) -> str | None:
    """The candidate sharing the most leading name parts with ``image_topic`` (the
    CameraInfo beside an image), the first on a tie; ``None`` when there is none."""
    if not candidates:
        return None
    parts = (image_topic or "").split("/")

    def shared(topic: str) -> int:
        n = 0
        for a, b in zip(parts, topic.split("/"), strict=False):
            if a != b:
                break
            n += 1
        return n

    return max(candidates, key=shared)
