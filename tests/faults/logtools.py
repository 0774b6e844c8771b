"""Make faulty logs from good ones with the real readers and writers (no mocks)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.writer import Writer
from rosbags.highlevel import AnyReader

#: ``mutate(topic, index_on_topic, message) -> message | None`` (None drops the message)
Mutation = Callable[[str, int, Any], Any]


def rewrite_log(src: Path, dst: Path, mutate: Mutation) -> None:
    """Copy a ROS 2 log into a bare MCAP, passing every decoded message through ``mutate``
    (which returns the message to write, its CDR bytes as they are, or ``None`` to drop it)."""
    with AnyReader([src]) as reader, dst.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="ratkf-tests")
        store = reader.typestore
        channels: dict[str, int] = {}
        schemas: dict[str, int] = {}
        counts: dict[str, int] = {}
        for conn, log_time, raw in reader.messages():
            index = counts.get(conn.topic, 0)
            counts[conn.topic] = index + 1
            msg = mutate(conn.topic, index, reader.deserialize(raw, conn.msgtype))
            if msg is None:
                continue
            if conn.msgtype not in schemas:
                text, _ = store.generate_msgdef(conn.msgtype, ros_version=2)
                schemas[conn.msgtype] = writer.register_schema(
                    conn.msgtype, "ros2msg", text.encode()
                )
            if conn.topic not in channels:
                channels[conn.topic] = writer.register_channel(
                    conn.topic, "cdr", schemas[conn.msgtype]
                )
            data = msg if isinstance(msg, bytes) else bytes(store.serialize_cdr(msg, conn.msgtype))
            writer.add_message(channels[conn.topic], log_time, data, log_time)
        writer.finish()


def stamp_of(msg: Any) -> int:
    """Header stamp in ns."""
    return int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)


def with_stamp(msg: Any, stamp_ns: int) -> Any:
    """Set the header stamp in place and return the message."""
    msg.header.stamp.sec = stamp_ns // 10**9
    msg.header.stamp.nanosec = stamp_ns % 10**9
    return msg
