from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ratkf_cli.logio.records import PoseSample
from ratkf_cli.sync.poses import LookupStatus, PoseBuffer


def _pose(t_ns: int, x: float, yaw: float) -> PoseSample:
    return PoseSample(
        t_ns,
        "odom",
        "base_link",
        np.array([x, 0.0, 0.0]),
        Rotation.from_euler("z", yaw).as_quat(),
        np.eye(6) * 1e-4,
    )


def test_interpolates_position_linearly_and_rotation_by_slerp() -> None:
    buf = PoseBuffer(max_gap_ns=10**9)
    assert buf.add(_pose(0, 0.0, 0.0)) is None
    assert buf.add(_pose(100, 1.0, 0.4)) is None
    found = buf.lookup(25)
    assert found.status is LookupStatus.OK and found.transform is not None
    np.testing.assert_allclose(found.transform.translation, [0.25, 0.0, 0.0])
    np.testing.assert_allclose(found.transform.rotation.as_euler("xyz")[2], 0.1, atol=1e-12)
    np.testing.assert_allclose(found.covariance, np.eye(6) * 1e-4)


def test_never_extrapolates_and_refuses_gaps() -> None:
    buf = PoseBuffer(max_gap_ns=50)
    buf.add(_pose(0, 0.0, 0.0))
    buf.add(_pose(100, 1.0, 0.0))
    assert buf.lookup(-1).status is LookupStatus.BEFORE_RANGE
    assert buf.lookup(101).status is LookupStatus.AFTER_RANGE
    assert buf.lookup(50).status is LookupStatus.GAP
    assert buf.lookup(100).status is LookupStatus.OK


def test_time_going_backwards_is_reported() -> None:
    buf = PoseBuffer(max_gap_ns=10**9)
    buf.add(_pose(100, 0.0, 0.0))
    assert buf.add(_pose(50, 0.0, 0.0)) == "pose_out_of_order"
    assert buf.add(_pose(100, 0.0, 0.0)) == "pose_duplicate"
    assert len(buf) == 1


def test_rotation_interpolation_equals_scipy_slerp_on_any_pair() -> None:
    from scipy.spatial.transform import Slerp

    rng = np.random.default_rng(3)
    for k in range(200):
        qa, qb = Rotation.random(2, random_state=rng).as_quat()
        if k % 5 == 1:  # nearly the same rotation (the chord branch)
            qb = qa + rng.normal(0.0, 1e-9, 4)
            qb /= np.linalg.norm(qb)
        if k % 3 == 0:
            qb = -qb  # the same rotation written with the other sign
        stamp = int(rng.integers(0, 1001))
        buf = PoseBuffer(max_gap_ns=10**9)
        buf.add(PoseSample(0, "odom", "base", np.zeros(3), qa, None))
        buf.add(PoseSample(1000, "odom", "base", np.ones(3), qb, None))
        found = buf.lookup(stamp)
        assert found.transform is not None
        slerp = Slerp([0.0, 1.0], Rotation.from_quat(np.stack([qa, qb])))
        expected = slerp([stamp / 1000])[0]
        angle = (found.transform.rotation.inv() * expected).magnitude()
        assert angle < 1e-9
