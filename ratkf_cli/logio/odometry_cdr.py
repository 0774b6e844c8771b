"""``nav_msgs/msg/Odometry`` straight from its ROS 2 CDR bytes to a pose sample.

The pose topic of a 15 Hz odometry log carries several messages per image, and building
rosbags' object tree of one Odometry (eleven nested messages, two arrays) costs about
as much as the rest of its handling. :func:`odometry_pose_fields` reads the few fields a
pose needs with three ``struct`` calls. It accepts only a well-formed little-endian
message (the fixed layout, NUL-terminated UTF-8 frame ids, nothing after the twist but
the padding rosbags also allows) and answers ``None`` for anything else, which the
caller then decodes with rosbags as before (so a bad message gets rosbags' error). The
floats are the message's bytes, so the pose is the same to the bit
(``tests/logio/test_odometry_cdr.py``).
"""

from __future__ import annotations

import struct

import numpy as np
from numpy.typing import NDArray

__all__ = ["ODOMETRY", "odometry_pose_fields"]

#: The message type this module reads.
ODOMETRY = "nav_msgs/msg/Odometry"

_STAMP_AND_LENGTH = struct.Struct("<iII")  # header.stamp sec, nanosec; frame_id length
_LENGTH = struct.Struct("<I")
_POSE = struct.Struct("<7d")  # position x y z, orientation x y z w
#: pose (7 + 36 float64) and twist (6 + 36 float64), after the child frame's padding
_BODY_BYTES = 8 * (7 + 36 + 6 + 36)


def odometry_pose_fields(
    data: bytes,
) -> tuple[int, str, str, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
    """``(stamp ns, frame_id, child_frame_id, position (3,), quat_xyzw (4,), pose
    covariance (6, 6))`` of an Odometry's CDR bytes (with their 4-byte encapsulation
    header), or ``None`` when the bytes are not a well-formed little-endian Odometry."""
    if len(data) < 4 + 12 or data[:2] != b"\x00\x01":
        return None
    body = memoryview(data)[4:]
    size = len(body)
    sec, nanosec, length = _STAMP_AND_LENGTH.unpack_from(body, 0)
    frame_end = 12 + length
    if length < 1 or frame_end > size or body[frame_end - 1] != 0:
        return None
    pos = (frame_end + 3) & ~3
    if pos + 4 > size:
        return None
    (length,) = _LENGTH.unpack_from(body, pos)
    child_end = pos + 4 + length
    if length < 1 or child_end > size or body[child_end - 1] != 0:
        return None
    pos = (child_end + 7) & ~7
    end = pos + _BODY_BYTES
    if not end <= size <= end + 3:  # rosbags: at most the padding after the last field
        return None
    try:
        frame = bytes(body[12 : frame_end - 1]).decode()
        child = bytes(body[child_end - length : child_end - 1]).decode()
    except UnicodeDecodeError:
        return None
    values = _POSE.unpack_from(body, pos)
    cov = np.frombuffer(body, dtype="<f8", count=36, offset=pos + 56).reshape(6, 6)
    stamp = sec * 1_000_000_000 + nanosec
    return stamp, frame, child, np.array(values[:3]), np.array(values[3:]), cov
