"""The camera pose handed from the synchroniser to the filters."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["CameraPose"]


@dataclass(frozen=True, slots=True, eq=False)
class CameraPose:
    """Pose of the camera optical frame in the world frame at one image.

    Attributes:
        stamp_ns: image header stamp, nanoseconds.
        rotation_wc: ``(3, 3)`` rotation camera → world (columns are the optical axes x, y, z).
        center_w: ``(3,)`` camera centre in the world frame, metres.
        covariance: ``(6, 6)`` covariance of a world-frame perturbation of the pose source
            (``δt`` metres, then ``δθ`` radians, rotation applied on the left: ``R' = exp(δθ) R``),
            or ``None`` when the source carries none.
        pivot_w: ``(3,)`` point the rotation perturbation turns about (the pose source's
            origin, e.g. ``base_link``), world frame, metres.
    """

    stamp_ns: int
    rotation_wc: NDArray[np.float64]
    center_w: NDArray[np.float64]
    covariance: NDArray[np.float64] | None
    pivot_w: NDArray[np.float64]

    @property
    def optical_axis_w(self) -> NDArray[np.float64]:
        """``(3,)`` unit viewing direction (optical z) in the world frame."""
        return self.rotation_wc[:, 2]
