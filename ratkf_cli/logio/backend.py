"""The interface every log backend implements, and helpers they share."""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Protocol

from rosbags.typesys import Stores

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.records import (
    AttachmentInfo,
    AttachmentRecord,
    ChannelInfo,
    Loss,
    MetadataRecord,
    RawMessage,
    TopicInfo,
)

__all__ = [
    "READ_LIBRARIES",
    "ROS2_TYPESTORE",
    "LogBackend",
    "is_damaged_input_error",
    "read_failure",
    "Ros1ToCdr",
    "ros1_type_name",
    "ros2_type_name",
    "topics_from_channels",
]

#: Modules whose exceptions mean damaged input (sqlite through apsw or sqlite3,
#: compression, MCAP records), not a bug of ratkf.
READ_LIBRARIES = ("rosbags", "mcap", "zstandard", "lz4", "backports", "apsw", "sqlite3", "bz2")


#: Built-in exceptions that the readers raise on damaged bytes (rosbags' ROS 1 reader
#: checks chunks with ``assert``; a garbled record length can exhaust memory, or not fit
#: a read size at all: OverflowError).
_DAMAGE_TYPES = (
    OSError,
    ValueError,
    KeyError,
    EOFError,
    AssertionError,
    MemoryError,
    OverflowError,
    struct.error,
)


def is_damaged_input_error(err: BaseException) -> bool:
    """Whether ``err``, raised while a reader library decodes a log, means damaged bytes
    (not a bug of ratkf): a built-in decoding error or one from a READ_LIBRARIES module."""
    return isinstance(err, _DAMAGE_TYPES) or type(err).__module__.startswith(READ_LIBRARIES)


def read_failure(path: Path, last_ns: int, err: BaseException) -> LogReadError:
    """The one-line error for a log that fails while its messages are streamed."""
    return LogReadError(f"{path}: cannot read messages after log time {last_ns} ns: {err}")


#: ROS 2 distribution whose definitions ROS 1 messages are converted into (CDR copies).
ROS2_TYPESTORE = Stores.ROS2_HUMBLE


class LogBackend(Protocol):
    """One container format behind :class:`ratkf_cli.logio.reader.Log`.

    Messages are streamed in log-time order, never loaded whole.
    """

    path: Path

    @property
    def container(self) -> str:
        """``rosbag1``, ``rosbag2`` or ``mcap``/``db3`` (bare file)."""
        ...

    @property
    def profile(self) -> str:
        """``ros1``, ``ros2`` or the MCAP profile as stored (``""`` when none)."""
        ...

    @property
    def warnings(self) -> tuple[str, ...]:
        """Problems found while opening that do not stop reading (one line each)."""
        ...

    @property
    def start_ns(self) -> int:
        """Log time of the first message, ns (0 for an empty log)."""
        ...

    @property
    def end_ns(self) -> int:
        """Log time of the last message, ns (0 for an empty log)."""
        ...

    @property
    def message_count(self) -> int:
        """Number of messages."""
        ...

    @property
    def losses(self) -> tuple[Loss, ...]:
        """Data that could not be read (recovery mode only), in file order; else ()."""
        ...

    def channels(self) -> list[ChannelInfo]:
        """Every stored channel with its schema as stored."""
        ...

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Raw messages in log-time order, optionally restricted to ``topics``."""
        ...

    def metadata_records(self) -> list[MetadataRecord]:
        """The MCAP metadata records, in file order (every storage file of a rosbag2
        directory in turn); ``[]`` for ROS 1 bags and sqlite3 rosbag2."""
        ...

    def attachments(self) -> Iterator[AttachmentRecord]:
        """Stream the MCAP attachments, in file order (like :meth:`metadata_records`);
        none for ROS 1 bags and sqlite3 rosbag2."""
        ...

    def attachment_infos(self) -> Iterator[AttachmentInfo]:
        """What :meth:`attachments` gives, without the bytes (from the attachment index
        where the file has a complete one)."""
        ...

    def decode(self, msg: RawMessage) -> Any:
        """The decoded message object."""
        ...

    def to_cdr(self, msg: RawMessage) -> bytes:
        """ROS 2 CDR bytes of a ROS message."""
        ...

    def schema_text(self, msgtype: str) -> str:
        """The ROS 2 ``.msg`` text of a ROS type with its dependencies."""
        ...

    def close(self) -> None:
        """Release the files."""
        ...


def ros2_type_name(name: str) -> str:
    """``sensor_msgs/Image`` → ``sensor_msgs/msg/Image`` (ROS 2 names are kept)."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def ros1_type_name(name: str) -> str:
    """``sensor_msgs/msg/Image`` → ``sensor_msgs/Image``."""
    parts = name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return f"{parts[0]}/{parts[2]}"
    return name


def topics_from_channels(channels: Iterable[ChannelInfo]) -> list[TopicInfo]:
    """One :class:`TopicInfo` per topic (counts summed over its channels), sorted by name."""
    by_topic: dict[str, list[ChannelInfo]] = {}
    for ch in channels:
        by_topic.setdefault(ch.topic, []).append(ch)
    return [
        TopicInfo(
            topic=topic,
            msgtype=chans[0].msgtype,
            count=sum(c.count for c in chans),
            serialization=chans[0].message_encoding,
        )
        for topic, chans in sorted(by_topic.items())
    ]


class Ros1ToCdr:
    """ROS 1 bytes to ROS 2 CDR with rosbags' byte-level ``ros1_to_cdr``.

    rosbags converts *into the ROS 2 definition* of a type (it drops ROS 1's
    ``Header.seq``), so the conversion runs in a ROS 2 typestore
    (:data:`ROS2_TYPESTORE`); types that store lacks (``turtlesim/Pose``,
    ``tf/tfMessage``) are added from the log's own ROS 1 definitions.
    """

    def __init__(self) -> None:
        from rosbags.typesys import get_typestore

        self._store = get_typestore(ROS2_TYPESTORE)
        self._known: set[str] = set()

    def add_definition(self, msgtype: str, ros1_text: str) -> None:
        """Register the types of one ROS 1 definition that the ROS 2 store lacks."""
        if msgtype in self._known:
            return
        from rosbags.typesys import get_types_from_msg

        types = get_types_from_msg(ros1_text, msgtype)
        missing = {k: v for k, v in types.items() if k not in self._store.types}
        if missing:
            self._store.register(missing)
        self._known.add(msgtype)

    def convert(self, data: bytes, msgtype: str) -> bytes:
        """CDR bytes (with the 4-byte encapsulation header) of ROS 1 ``data``."""
        return bytes(self._store.ros1_to_cdr(data, msgtype))

    def schema_text(self, msgtype: str) -> str:
        """The ROS 2 ``.msg`` text the converted bytes follow."""
        return str(self._store.generate_msgdef(msgtype, ros_version=2)[0])
