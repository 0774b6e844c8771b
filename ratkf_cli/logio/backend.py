"""The interface every log backend implements, and helpers they share."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Protocol

from ratkf_cli.logio.records import ChannelInfo, RawMessage, TopicInfo

__all__ = ["LogBackend", "ros1_type_name", "ros2_type_name", "topics_from_channels"]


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

    def channels(self) -> list[ChannelInfo]:
        """Every stored channel with its schema as stored."""
        ...

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Raw messages in log-time order, optionally restricted to ``topics``."""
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
