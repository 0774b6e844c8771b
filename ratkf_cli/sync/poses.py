"""Pose buffer with interpolation at image stamps."""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.logio.records import PoseSample
from ratkf_cli.skips import SkipReason

if TYPE_CHECKING:  # scipy is imported on first use (start-up time)
    from scipy.spatial.transform import Rotation

__all__ = ["LookupStatus", "PoseBuffer", "PoseLookup"]


class LookupStatus(enum.Enum):
    """Outcome of a pose look-up at an image stamp."""

    OK = "ok"
    BEFORE_RANGE = SkipReason.BEFORE_POSE_RANGE.value
    AFTER_RANGE = SkipReason.AFTER_POSE_RANGE.value
    GAP = SkipReason.POSE_GAP.value

    @property
    def skip_reason(self) -> SkipReason:
        """The skip reason of an image whose look-up failed (not for ``OK``)."""
        return SkipReason(self.value)


@dataclass(frozen=True, slots=True, eq=False)
class PoseLookup:
    """A pose interpolated at a stamp.

    Attributes:
        status: whether the look-up succeeded.
        transform: world ``<-`` pose-child transform (``None`` unless OK).
        covariance: ``(6, 6)`` world-frame covariance (δt m, δθ rad), or ``None``.
    """

    status: LookupStatus
    transform: RigidTransform | None = None
    covariance: NDArray[np.float64] | None = None


class PoseBuffer:
    """Poses in stamp order; interpolates position linearly and rotation by SLERP.

    Args:
        max_gap_ns: largest stamp gap between two poses that may be interpolated across, ns.
    """

    def __init__(self, max_gap_ns: int) -> None:
        self.max_gap_ns = max_gap_ns
        self._poses: deque[PoseSample] = deque()
        self.first_ns: int | None = None

    def __len__(self) -> int:
        return len(self._poses)

    @property
    def latest_ns(self) -> int | None:
        """Stamp of the newest pose, ns."""
        return self._poses[-1].stamp_ns if self._poses else None

    @property
    def child_frame_id(self) -> str:
        """Child frame named by the newest pose (``""`` when none or not named)."""
        return self._poses[-1].child_frame_id if self._poses else ""

    def add(self, pose: PoseSample) -> SkipReason | None:
        """Append a pose; give a skip reason (``pose_out_of_order``/``pose_duplicate``) or None."""
        if self._poses:
            last = self._poses[-1].stamp_ns
            if pose.stamp_ns < last:
                return SkipReason.POSE_OUT_OF_ORDER
            if pose.stamp_ns == last:
                return SkipReason.POSE_DUPLICATE
        if self.first_ns is None:
            self.first_ns = pose.stamp_ns
        self._poses.append(pose)
        return None

    def trim_before(self, stamp_ns: int) -> None:
        """Drop poses no longer needed for stamps at or after ``stamp_ns`` (keeps one before)."""
        while len(self._poses) >= 2 and self._poses[1].stamp_ns <= stamp_ns:
            self._poses.popleft()

    def lookup(self, stamp_ns: int) -> PoseLookup:
        """Interpolate the pose at ``stamp_ns``; never extrapolates."""
        poses = self._poses
        if not poses or stamp_ns < poses[0].stamp_ns:
            return PoseLookup(LookupStatus.BEFORE_RANGE)
        if stamp_ns > poses[-1].stamp_ns:
            return PoseLookup(LookupStatus.AFTER_RANGE)
        i = 0
        while i + 1 < len(poses) and poses[i + 1].stamp_ns < stamp_ns:
            i += 1
        a = poses[i]
        if a.stamp_ns == stamp_ns or i + 1 == len(poses):
            return PoseLookup(LookupStatus.OK, _transform(a), a.covariance)
        b = poses[i + 1]
        if b.stamp_ns == stamp_ns:
            return PoseLookup(LookupStatus.OK, _transform(b), b.covariance)
        if b.stamp_ns - a.stamp_ns > self.max_gap_ns:
            return PoseLookup(LookupStatus.GAP)
        w = (stamp_ns - a.stamp_ns) / (b.stamp_ns - a.stamp_ns)
        position = (1.0 - w) * a.position + w * b.position
        rotation = _slerp(a.quat_xyzw, b.quat_xyzw, w)
        cov = _blend(a.covariance, b.covariance, w)
        return PoseLookup(LookupStatus.OK, RigidTransform(rotation, position), cov)


def _slerp(
    quat_a_xyzw: NDArray[np.float64], quat_b_xyzw: NDArray[np.float64], w: float
) -> Rotation:
    """The rotation a fraction ``w`` in [0, 1] of the way from ``a`` to ``b`` (shortest arc).

    The same rotation as ``scipy.spatial.transform.Slerp`` on the two key rotations, with
    scalar arithmetic on the two unit quaternions (one image needs one interpolation; a
    ``Slerp`` object costs about 0.2 ms to build).
    """
    from scipy.spatial.transform import Rotation

    qa = [float(v) for v in quat_a_xyzw]
    qb = [float(v) for v in quat_b_xyzw]
    cos_angle = sum(x * y for x, y in zip(qa, qb, strict=True))
    if cos_angle < 0.0:  # q and -q are the same rotation: take the shorter way round
        qb, cos_angle = [-v for v in qb], -cos_angle
    if cos_angle > 1.0 - 1e-12:  # (nearly) the same rotation: the chord is the arc
        wa, wb = 1.0 - w, w
    else:
        angle = math.acos(cos_angle)
        wa = math.sin((1.0 - w) * angle) / math.sin(angle)
        wb = math.sin(w * angle) / math.sin(angle)
    return Rotation.from_quat([wa * x + wb * y for x, y in zip(qa, qb, strict=True)])


def _transform(p: PoseSample) -> RigidTransform:
    return RigidTransform.from_xyz_quat(p.position, p.quat_xyzw)


def _blend(
    a: NDArray[np.float64] | None, b: NDArray[np.float64] | None, w: float
) -> NDArray[np.float64] | None:
    if a is None or b is None:
        return a if b is None else b
    return (1.0 - w) * a + w * b
