"""Frozen records produced by the log readers and message adapters."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["PoseSample", "RawMessage", "StaticTransform", "TopicInfo"]


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a log.

    Attributes:
        topic: topic name.
        msgtype: ROS 2 style type name, e.g. ``sensor_msgs/msg/Image``.
        count: number of messages.
        serialization: ``cdr`` or ``ros1``.
    """

    topic: str
    msgtype: str
    count: int
    serialization: str


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One undecoded message, in log-time order.

    Attributes:
        topic: topic name.
        msgtype: ROS 2 style type name.
        log_time_ns: log (receive) time, nanoseconds.
        data: serialised bytes as stored in the log.
        serialization: ``cdr`` or ``ros1``.
    """

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    serialization: str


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
