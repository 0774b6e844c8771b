"""Odometry read straight from its CDR bytes: the pose rosbags' objects give, to the bit."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from ratkf_cli.logio import adapters
from ratkf_cli.logio.odometry_cdr import ODOMETRY, odometry_pose_fields
from ratkf_cli.logio.records import PoseSample

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types


def _odometry(frame: str, child: str, rng: np.random.Generator, sec: int = 7) -> object:
    q = rng.normal(size=4)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](*rng.normal(size=3).tolist()),
        orientation=T["geometry_msgs/msg/Quaternion"](*(q / np.linalg.norm(q)).tolist()),
    )
    a = rng.normal(size=(6, 6)) * 1e-2
    twist = T["geometry_msgs/msg/Twist"](
        linear=T["geometry_msgs/msg/Vector3"](*rng.normal(size=3).tolist()),
        angular=T["geometry_msgs/msg/Vector3"](*rng.normal(size=3).tolist()),
    )
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=123_456_789), frame_id=frame
    )
    return T[ODOMETRY](
        header=header,
        child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=(a @ a.T).ravel()),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=rng.random(36)),
    )


def _same(a: PoseSample, b: PoseSample) -> bool:
    arrays = ("position", "quat_xyzw", "covariance")
    return (a.stamp_ns, a.frame_id, a.child_frame_id) == (
        b.stamp_ns,
        b.frame_id,
        b.child_frame_id,
    ) and all(getattr(a, k).tobytes() == getattr(b, k).tobytes() for k in arrays)


@pytest.mark.parametrize("frame", ["", "o", "odom", "odom_frame", "wörld"])
@pytest.mark.parametrize("child", ["", "b", "base_link", "base_footprint_7"])
def test_fields_give_the_pose_of_rosbags_objects(frame: str, child: str) -> None:
    """Every alignment of the two frame ids (and non-ASCII ones): the same pose."""
    rng = np.random.default_rng(len(frame) * 10 + len(child))
    msg = _odometry(frame, child, rng)
    data = bytes(STORE.serialize_cdr(msg, ODOMETRY))
    fields = odometry_pose_fields(data)
    assert fields is not None
    decoded = STORE.deserialize_cdr(data, ODOMETRY)
    assert _same(adapters.pose_sample(*fields), adapters.pose_from_message(decoded))


def test_anything_but_a_well_formed_little_endian_odometry_is_left_to_rosbags() -> None:
    """Truncated, trailing bytes past the padding, big-endian, a missing terminator,
    bad UTF-8: ``None`` (the caller decodes with rosbags, which reports the error)."""
    rng = np.random.default_rng(3)
    data = bytes(STORE.serialize_cdr(_odometry("odom", "base_link", rng), ODOMETRY))
    assert odometry_pose_fields(data) is not None
    assert odometry_pose_fields(data + b"\0" * 3) is not None  # padding rosbags accepts too
    big = bytes(
        STORE.serialize_cdr(_odometry("odom", "base_link", rng), ODOMETRY, little_endian=False)
    )
    no_nul = bytearray(data)
    no_nul[4 + 12 + 4] = ord("x")  # the frame id's terminator ("odom" + NUL at 12..16)
    bad_utf8 = bytearray(data)
    bad_utf8[4 + 12] = 0xFF
    for bad in (data[:-1], data[:20], data + b"\0" * 4, big, bytes(no_nul), bytes(bad_utf8)):
        assert odometry_pose_fields(bad) is None


def test_an_odometry_log_runs_through_the_fast_path() -> None:
    """The bundled sample's poses (Odometry): the same samples by both paths."""
    from pathlib import Path

    from ratkf_cli.logio.reader import open_log

    sample = Path(__file__).resolve().parents[2] / "sample_logs" / "corridor.mcap"
    count = 0
    with open_log(sample) as log:
        for raw in log.messages(None):
            if raw.msgtype == ODOMETRY and count < 50:
                fields = odometry_pose_fields(raw.data)
                assert fields is not None
                slow = adapters.pose_from_message(log.decode(raw))
                assert _same(adapters.pose_sample(*fields), slow)
                count += 1
    assert count == 50
