"""A ROS 1 bag sink (``--format bag``) through ``rosbags.rosbag1.Writer``.

The simulator builds ROS 2 Humble message objects; this sink converts each one to the
ROS 1 Noetic type of the same name, field by field (``CameraInfo.k`` → ``K``; ROS 1
``Header.seq`` counts the messages of the topic), and serialises it with rosbags' ROS 1
serialiser. Values are copied unchanged (float64 stays float64, stamps keep their
nanoseconds), so the bag holds the same data as the ROS 2 formats.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np
from rosbags.rosbag1 import Writer as Rosbag1Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ratkf_cli.errors import LogWriteError

__all__ = ["ROS1_TYPESTORE", "Rosbag1Sink", "to_ros1"]

#: ROS 1 typestore the bag's definitions come from: Noetic, plus ``tf2_msgs/TFMessage``
#: (the Noetic store of rosbags lacks it; its definition is the one tf2_msgs ships).
ROS1_TYPESTORE = get_typestore(Stores.ROS1_NOETIC)
ROS1_TYPESTORE.register(
    get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
)


def to_ros1(message: Any, seq: int = 0) -> Any:
    """The ROS 1 Noetic object of a ROS 2 typestore object (same type name).

    Fields are matched by name, case-insensitively (``k`` → ``K``); a ROS 1 field the
    ROS 2 message lacks may only be ``Header.seq``, set to ``seq``.

    Raises:
        LogWriteError: the type has no ROS 1 counterpart or a field cannot be matched.
    """
    msgtype = message.__msgtype__
    cls = ROS1_TYPESTORE.types.get(msgtype)
    if cls is None:
        raise LogWriteError(f"type {msgtype!r} has no ROS 1 definition")
    ros2_fields = {name.lower(): name for name in message.__dataclass_fields__}
    values: dict[str, Any] = {}
    # rosbags' message classes are dataclasses; its MsgType protocol does not say so
    for name in cast(Any, cls).__dataclass_fields__:
        if name == "__msgtype__":
            continue
        source = ros2_fields.get(name.lower())
        if source is None:
            if name == "seq":
                values[name] = seq
                continue
            raise LogWriteError(f"{msgtype}: ROS 1 field {name!r} has no ROS 2 counterpart")
        values[name] = _convert(getattr(message, source), seq)
    return cls(**values)


def _convert(value: Any, seq: int) -> Any:
    if hasattr(value, "__msgtype__"):
        return to_ros1(value, seq)
    if isinstance(value, list):
        return [_convert(v, seq) for v in value]
    if isinstance(value, np.ndarray):
        return value.copy()
    return value


class Rosbag1Sink:
    """A ROS 1 bag (uncompressed chunks) through ``rosbags.rosbag1.Writer``.

    Args:
        path: bag file to create.
        metadata: ignored (ROS 1 bags have no metadata records; the truth file carries
            the parameters).
    """

    def __init__(self, path: Path, metadata: dict[str, dict[str, str]] | None = None) -> None:
        del metadata
        self._writer = Rosbag1Writer(path)
        self._writer.open()
        self._topics: list[tuple[Any, str, int]] = []  # (connection, msgtype, seq)

    def add_topic(self, topic: str, msgtype: str, *, latched: bool = False) -> int:
        """See :meth:`LogSink.add_topic`."""
        if msgtype not in ROS1_TYPESTORE.types:
            raise LogWriteError(f"{topic}: type {msgtype!r} has no ROS 1 definition")
        conn = self._writer.add_connection(
            topic, msgtype, typestore=ROS1_TYPESTORE, latching=1 if latched else 0
        )
        self._topics.append((conn, msgtype, 0))
        return len(self._topics) - 1

    def write(self, topic_id: int, log_time_ns: int, message: Any) -> None:
        """See :meth:`LogSink.write` (``Header.seq`` counts the topic's messages)."""
        conn, msgtype, seq = self._topics[topic_id]
        data = ROS1_TYPESTORE.serialize_ros1(to_ros1(message, seq), msgtype)
        self._writer.write(conn, log_time_ns, bytes(data))
        self._topics[topic_id] = (conn, msgtype, seq + 1)

    def close(self) -> None:
        """See :meth:`LogSink.close`."""
        self._writer.close()

    def abort(self) -> None:
        """See :meth:`LogSink.abort`."""
        try:
            self._writer.close()
        except Exception:  # noqa: BLE001 - the partial file is removed by the caller
            return
