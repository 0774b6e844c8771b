"""Rigid transforms on top of :mod:`scipy.spatial.transform`.

scipy is imported on first use, not with this module: it costs about 0.3 s, and the
command line must start (``--help``, a missing file) without it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

__all__ = ["RigidTransform", "skew"]


@dataclass(frozen=True, slots=True)
class RigidTransform:
    """A rigid transform ``parent <- child``: ``p_parent = rotation.apply(p_child) + translation``.

    Attributes:
        rotation: rotation of the child frame in the parent frame.
        translation: ``(3,)`` origin of the child frame in the parent frame, metres.
    """

    rotation: Rotation
    translation: NDArray[np.float64]

    @staticmethod
    def identity() -> RigidTransform:
        """The identity transform."""
        from scipy.spatial.transform import Rotation

        return RigidTransform(Rotation.identity(), np.zeros(3))

    @staticmethod
    def from_xyz_quat(xyz: NDArray[np.float64], quat_xyzw: NDArray[np.float64]) -> RigidTransform:
        """Build from a ``(3,)`` translation (m) and a ``(4,)`` quaternion ``x y z w``."""
        from scipy.spatial.transform import Rotation

        return RigidTransform(
            Rotation.from_quat(np.asarray(quat_xyzw, dtype=np.float64)),
            np.asarray(xyz, dtype=np.float64).reshape(3),
        )

    def __matmul__(self, other: RigidTransform) -> RigidTransform:
        """Compose ``self * other`` (apply ``other`` first)."""
        return RigidTransform(
            self.rotation * other.rotation,
            self.rotation.apply(other.translation) + self.translation,
        )

    def inverse(self) -> RigidTransform:
        """The transform ``child <- parent``."""
        inv = self.rotation.inv()
        return RigidTransform(inv, -inv.apply(self.translation))

    def apply(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Map ``(N, 3)`` or ``(3,)`` points from the child frame to the parent frame."""
        return self.rotation.apply(points) + self.translation

    @property
    def matrix(self) -> NDArray[np.float64]:
        """``(3, 3)`` rotation matrix."""
        return self.rotation.as_matrix()

    @property
    def quat_xyzw(self) -> NDArray[np.float64]:
        """``(4,)`` quaternion ``x y z w``."""
        return self.rotation.as_quat()


def skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cross-product matrices: ``skew(a) @ b == cross(a, b)``.

    Args:
        v: ``(..., 3)`` vectors.

    Returns:
        ``(..., 3, 3)`` skew-symmetric matrices.
    """
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out
