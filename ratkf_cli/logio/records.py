"""Frozen records produced by the log readers and message adapters."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.skips import SkipReason

__all__ = [
    "Loss",
    "AttachmentInfo",
    "AttachmentRecord",
    "ChannelInfo",
    "MetadataRecord",
    "PoseSample",
    "RawMessage",
    "StaticTransform",
    "TopicInfo",
]


@dataclass(frozen=True, slots=True)
class Loss:
    """Data that could not be read.

    Attributes:
        reason: ``mcap_bad_chunk`` (one chunk skipped), ``mcap_truncated`` (the tail
            from ``start_byte`` on could not be read) or ``mcap_unreadable_file`` (one
            storage file of a split rosbag2 bag).
        detail: one line naming the file, the byte range and the log times around it.
    """

    reason: SkipReason
    detail: str


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a log.

    Attributes:
        topic: topic name.
        msgtype: ROS 2 style type name, e.g. ``sensor_msgs/msg/Image``.
        count: number of messages.
        serialization: message encoding: ``cdr``, ``ros1``, ``protobuf`` or ``json``.
    """

    topic: str
    msgtype: str
    count: int
    serialization: str


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """One stored channel (connection) of a log, as a lossless copy needs it.

    Attributes:
        channel_id: backend id, matches :attr:`RawMessage.channel_id`.
        topic: topic name.
        msgtype: ROS 2 style type name (``sensor_msgs/msg/Image``) or the schema name of a
            non-ROS schema (``foxglove.CompressedImage``).
        schema_name: schema name as stored (``sensor_msgs/Image`` for ROS 1).
        schema_encoding: ``ros1msg``, ``ros2msg``, ``ros2idl``, ``protobuf`` or ``jsonschema``.
        schema_data: schema bytes as stored (the message definition text, a
            FileDescriptorSet, a JSON schema).
        message_encoding: ``ros1``, ``cdr``, ``protobuf`` or ``json``.
        metadata: channel metadata (MCAP channel metadata, rosbag2 QoS, ROS 1 callerid).
        count: number of messages.
    """

    channel_id: int
    topic: str
    msgtype: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    metadata: dict[str, str]
    count: int


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One undecoded message, in log-time order.

    Attributes:
        topic: topic name.
        msgtype: ROS 2 style type name.
        log_time_ns: log (receive) time, nanoseconds.
        data: serialised bytes as stored in the log.
        serialization: ``cdr``, ``ros1``, ``protobuf`` or ``json``.
        channel_id: the :class:`ChannelInfo` it belongs to.
        publish_time_ns: publish time where the container stores one (MCAP), else the
            log time, nanoseconds.
        sequence: MCAP sequence number, else 0.
    """

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    serialization: str
    channel_id: int = 0
    publish_time_ns: int | None = None
    sequence: int = 0


@dataclass(frozen=True, slots=True)
class MetadataRecord:
    """One MCAP metadata record of a log (ROS 1 bags and sqlite3 rosbag2 have none).

    Attributes:
        name: record name as stored (e.g. ``rosbag2``, ``ratkf``); names may repeat.
        metadata: the record's string keys and values, as stored.
    """

    name: str
    metadata: dict[str, str]


@dataclass(frozen=True, slots=True)
class AttachmentRecord:
    """One MCAP attachment of a log (ROS 1 bags and sqlite3 rosbag2 have none).

    Attributes:
        name: attachment name as stored (e.g. ``calibration.yaml``).
        media_type: media type as stored (e.g. ``text/yaml``; may be empty).
        log_time_ns: time the attachment was recorded, nanoseconds.
        create_time_ns: time the attachment was created, nanoseconds (0: unknown).
        data: the attachment's bytes.
    """

    name: str
    media_type: str
    log_time_ns: int
    create_time_ns: int
    data: bytes


@dataclass(frozen=True, slots=True)
class AttachmentInfo:
    """One MCAP attachment without its bytes (what the file's attachment index holds).

    Attributes:
        name: attachment name as stored.
        media_type: media type as stored (may be empty).
        size: length of its data, bytes.
        log_time_ns: time it was recorded, nanoseconds since the epoch.
        create_time_ns: time it was created, nanoseconds since the epoch (0: unknown).
    """

    name: str
    media_type: str
    size: int
    log_time_ns: int
    create_time_ns: int


@dataclass(frozen=True, slots=True, eq=False)
class PoseSample:
    """A pose of ``child_frame_id`` in ``frame_id`` at one time.

    Attributes:
        stamp_ns: header stamp, nanoseconds.
        frame_id: parent (world) frame.
        child_frame_id: the moving frame (e.g. ``base_link``); may be empty when the
            source does not say (PoseStamped).
        position: ``(3,)`` metres.
        quat_xyzw: ``(4,)`` unit quaternion.
        covariance: ``(6, 6)`` ROS order (x, y, z, rotX, rotY, rotZ; m², rad²), or ``None``.
    """

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    position: NDArray[np.float64]
    quat_xyzw: NDArray[np.float64]
    covariance: NDArray[np.float64] | None


@dataclass(frozen=True, slots=True, eq=False)
class StaticTransform:
    """One ``/tf_static`` link ``parent <- child``.

    Attributes:
        parent: parent frame id.
        child: child frame id.
        translation: ``(3,)`` child origin in the parent, metres.
        quat_xyzw: ``(4,)`` rotation of the child in the parent.
    """

    parent: str
    child: str
    translation: NDArray[np.float64]
    quat_xyzw: NDArray[np.float64]
