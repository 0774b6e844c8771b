"""A description of a log for ``ratkf info``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from ratkf_cli.errors import LogReadError, MissingInputError
from ratkf_cli.logio import adapters
from ratkf_cli.logio.reader import Log, Loss, open_log
from ratkf_cli.logio.records import AttachmentInfo, TopicInfo
from ratkf_cli.logio.topics import (
    TopicSelection,
    dynamic_tf_topics,
    is_static_tf_topic,
    select_topics,
)

__all__ = [
    "CameraInfoSummary",
    "LogInfo",
    "MetadataSummary",
    "TfLink",
    "TopicSummary",
    "describe_log",
]


@dataclass(frozen=True, slots=True)
class TopicSummary:
    """One topic: type, count, mean rate over the log's duration (Hz; ``None`` for fewer
    than two messages, which have no rate), message encoding."""

    topic: str
    msgtype: str
    count: int
    rate_hz: float | None
    serialization: str = ""


@dataclass(frozen=True, slots=True)
class CameraInfoSummary:
    """The first message of a CameraInfo topic: size (px), model, intrinsics (px)."""

    topic: str
    width: int
    height: int
    model: str
    fx: float
    fy: float
    cx: float
    cy: float
    frame_id: str


@dataclass(frozen=True, slots=True)
class TfLink:
    """One tf link ``parent -> child``: static (``/tf_static``) or dynamic, with its count."""

    parent: str
    child: str
    static: bool
    count: int
    topic: str


@dataclass(frozen=True, slots=True)
class MetadataSummary:
    """One MCAP metadata record: its name and its key names, sorted (values left out)."""

    name: str
    keys: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class LogInfo:
    """What a log holds and which topics ``ratkf run`` would read."""

    path: str
    container: str
    message_count: int
    start_ns: int
    end_ns: int
    topics: tuple[TopicSummary, ...]
    selection: TopicSelection | None
    selection_problem: str | None
    profile: str = ""
    encodings: tuple[str, ...] = ()
    camera_infos: tuple[CameraInfoSummary, ...] = ()
    tf_links: tuple[TfLink, ...] = ()
    warnings: tuple[str, ...] = ()
    #: the MCAP metadata records, in file order (none for ROS 1 bags and sqlite3 storage)
    metadata: tuple[MetadataSummary, ...] = ()
    #: the MCAP attachments, in file order (none for ROS 1 bags and sqlite3 storage)
    attachments: tuple[AttachmentInfo, ...] = ()
    #: what could not be read of a damaged MCAP (``on_corrupt="skip"``), in file order
    losses: tuple[Loss, ...] = ()

    @property
    def duration_s(self) -> float:
        """Time between the first and the last message, seconds."""
        return (self.end_ns - self.start_ns) / 1e9

    def to_dict(self) -> dict[str, object]:
        """JSON-ready description (stable keys)."""
        return {
            "path": self.path,
            "container": self.container,
            "profile": self.profile,
            "encodings": list(self.encodings),
            "message_count": self.message_count,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "topics": [dataclasses.asdict(t) for t in self.topics],
            "camera_infos": [dataclasses.asdict(c) for c in self.camera_infos],
            "tf_tree": [dataclasses.asdict(link) for link in self.tf_links],
            "run_selection": dataclasses.asdict(self.selection) if self.selection else None,
            "run_problem": self.selection_problem,
            "warnings": list(self.warnings),
            "metadata": [{"name": m.name, "keys": list(m.keys)} for m in self.metadata],
            "attachments": [dataclasses.asdict(a) for a in self.attachments],
            "losses": [dataclasses.asdict(loss) for loss in self.losses],
        }


def _camera_infos(
    log: Log, topics: list[TopicInfo], problems: list[str]
) -> list[CameraInfoSummary]:
    out = []
    for t in topics:
        if t.msgtype not in adapters.CAMERA_INFO_TYPES or t.count == 0:
            continue
        for raw in log.messages([t.topic]):  # the first message only
            try:
                cam = adapters.camera_model_from_info(log.decode(raw))
            except (adapters.MessageError, LogReadError) as err:
                problems.append(f"{t.topic} at {raw.log_time_ns} ns: {err}")
                break
            K = cam.K
            out.append(
                CameraInfoSummary(
                    t.topic,
                    cam.width,
                    cam.height,
                    cam.distortion_model,
                    float(K[0, 0]),
                    float(K[1, 1]),
                    float(K[0, 2]),
                    float(K[1, 2]),
                    cam.frame_id,
                )
            )
            break
    return out


def _tf_links(log: Log, topics: list[TopicInfo], problems: list[str]) -> list[TfLink]:
    """Every link of the tf topics (one streaming pass over them)."""
    static = {t.topic for t in topics if is_static_tf_topic(t)}
    tf_topics = sorted(static | {t.topic for t in dynamic_tf_topics(topics)})
    if not tf_topics:
        return []
    counts: dict[tuple[str, str, str], int] = {}
    for raw in log.messages(tf_topics):
        try:
            links = adapters.transforms_from_tf(log.decode(raw))
        except (adapters.MessageError, LogReadError) as err:
            problems.append(f"{raw.topic} at {raw.log_time_ns} ns: {err}")
            continue
        for link in links:
            key = (raw.topic, link.parent, link.child)
            counts[key] = counts.get(key, 0) + 1
    return [
        TfLink(parent, child, topic in static, n, topic)
        for (topic, parent, child), n in sorted(
            counts.items(), key=lambda kv: (kv[0][0] not in static, kv[0][1], kv[0][2])
        )
    ]


def _metadata(log: Log, problems: list[str]) -> list[MetadataSummary]:
    """The metadata records' names and keys; a damaged record becomes a problem."""
    try:
        records = log.metadata_records()
    except LogReadError as err:
        problems.append(str(err))
        return []
    return [MetadataSummary(r.name, tuple(sorted(r.metadata))) for r in records]


def _attachments(log: Log, problems: list[str]) -> list[AttachmentInfo]:
    """The attachments without their bytes (from the attachment index when complete);
    those before a damaged one are kept and the damage becomes a problem."""
    out: list[AttachmentInfo] = []
    try:
        for info in log.attachment_infos():
            out.append(info)
    except LogReadError as err:
        problems.append(str(err))
    return out


def describe_log(
    path: str | Path,
    camera_topic: str | None = None,
    pose_topic: str | None = None,
    *,
    pose_tf: tuple[str, str] | None = None,
    need_camera_info: bool = True,
    on_corrupt: str = "stop",
) -> LogInfo:
    """Describe a log: its index, the first message of each CameraInfo topic, the links
    of its tf topics (never the image or pose streams), its MCAP metadata records and
    attachments (their names, keys and sizes; a damaged one becomes a warning).

    Args:
        path: the log.
        camera_topic, pose_topic, pose_tf, need_camera_info: as ``ratkf run`` would be
            given them (``--camera-topic``, ``--pose-topic``, ``--pose-tf``,
            ``--intrinsics``), for the pairing shown.
        on_corrupt: as :func:`~ratkf_cli.logio.reader.open_log`: ``skip`` describes what
            is readable of a damaged MCAP and lists the rest in ``losses``.

    Raises:
        LogReadError: the log cannot be opened.
    """
    with open_log(path, on_corrupt) as log:
        topics = log.topics()
        duration = (log.end_ns - log.start_ns) / 1e9
        summaries = tuple(
            TopicSummary(
                t.topic,
                t.msgtype,
                t.count,
                t.count / duration if duration > 0 and t.count >= 2 else None,
                t.serialization,
            )
            for t in topics
        )
        try:
            selection: TopicSelection | None = select_topics(
                topics,
                str(path),
                camera_topic,
                pose_topic,
                need_camera_info=need_camera_info,
                pose_tf=pose_tf,
            )
            problem = None
        except MissingInputError as err:
            selection, problem = None, str(err)
        problems: list[str] = []
        cameras = _camera_infos(log, topics, problems)
        links = _tf_links(log, topics, problems)
        metadata = _metadata(log, problems)
        attachments = _attachments(log, problems)
        return LogInfo(
            path=str(path),
            container=log.container,
            message_count=log.message_count,
            start_ns=log.start_ns,
            end_ns=log.end_ns,
            topics=summaries,
            selection=selection,
            selection_problem=problem,
            profile=log.profile,
            encodings=log.encodings,
            camera_infos=tuple(cameras),
            tf_links=tuple(links),
            warnings=(*log.warnings, *problems),
            metadata=tuple(metadata),
            attachments=tuple(attachments),
            losses=log.losses,
        )
