"""Pinhole camera models with ROS distortion models.

Pixels follow the ROS/OpenCV convention: ``u`` to the right, ``v`` down, origin at the
centre of the top-left pixel. The optical frame has ``x`` right, ``y`` down, ``z`` forward.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import LogReadError

__all__ = ["DISTORTION_MODELS", "CameraModel"]

#: ROS ``CameraInfo.distortion_model`` values understood, with the number of coefficients.
DISTORTION_MODELS: dict[str, tuple[int, ...]] = {
    "plumb_bob": (4, 5),
    "rational_polynomial": (8, 12, 14),
    "equidistant": (4,),
}


@dataclass(frozen=True, slots=True, eq=False)
class CameraModel:
    """Intrinsics and lens distortion of one camera.

    Attributes:
        width: image width, pixels.
        height: image height, pixels.
        K: ``(3, 3)`` camera matrix, pixels.
        D: ``(n,)`` distortion coefficients in ROS order for ``distortion_model``.
        distortion_model: ``plumb_bob``, ``rational_polynomial`` or ``equidistant``.
        frame_id: optical frame of the camera (``CameraInfo.header.frame_id``).
    """

    width: int
    height: int
    K: NDArray[np.float64]
    D: NDArray[np.float64]
    distortion_model: str = "plumb_bob"
    frame_id: str = ""
    _zero_distortion: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        D = np.asarray(self.D, dtype=np.float64).ravel()
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", D)
        object.__setattr__(self, "_zero_distortion", not np.any(D))
        fx, fy = K[0, 0], K[1, 1]
        if not (np.isfinite(K).all() and fx > 0 and fy > 0):
            raise LogReadError(
                f"camera {self.frame_id!r}: invalid focal length fx={fx!r} fy={fy!r}"
            )
        if not np.isfinite(D).all():
            raise LogReadError(f"camera {self.frame_id!r}: non-finite distortion {D.tolist()!r}")
        if self.width <= 0 or self.height <= 0:
            raise LogReadError(
                f"camera {self.frame_id!r}: invalid image size {self.width}x{self.height}"
            )
        counts = DISTORTION_MODELS.get(self.distortion_model)
        if counts is None:
            if self._zero_distortion or D.size == 0:
                object.__setattr__(self, "distortion_model", "plumb_bob")
            else:
                raise LogReadError(
                    f"camera {self.frame_id!r}: unknown distortion model "
                    f"{self.distortion_model!r} (known: {', '.join(DISTORTION_MODELS)})"
                )
        elif D.size and D.size not in counts and not self._zero_distortion:
            raise LogReadError(
                f"camera {self.frame_id!r}: {self.distortion_model} needs "
                f"{' or '.join(map(str, counts))} coefficients, got {D.size}"
            )

    @property
    def is_fisheye(self) -> bool:
        """True for the ``equidistant`` (Kannala-Brandt) model."""
        return self.distortion_model == "equidistant"

    def _cv_distortion(self) -> NDArray[np.float64]:
        if self.is_fisheye:
            return np.resize(self.D, 4)
        return self.D if self.D.size >= 4 else np.zeros(5)

    def undistort_pixels(self, raw_px: NDArray[np.float64]) -> NDArray[np.float64]:
        """Map raw (distorted) pixels to ideal pinhole pixels with the same ``K``.

        Args:
            raw_px: ``(N, 2)`` raw pixel coordinates ``(u, v)``.

        Returns:
            ``(N, 2)`` undistorted pixel coordinates, pixels.
        """
        pts = np.asarray(raw_px, dtype=np.float64).reshape(-1, 1, 2)
        if pts.shape[0] == 0 or self._zero_distortion:
            return pts.reshape(-1, 2).copy()
        if self.is_fisheye:
            out = cv2.fisheye.undistortPoints(pts, self.K, self._cv_distortion(), P=self.K)
        else:
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
            out = cv2.undistortPoints(
                pts, self.K, self._cv_distortion(), None, None, self.K, criteria
            )
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    def normalized_to_raw(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Apply lens distortion and intrinsics to normalised image coordinates.

        Args:
            xy: ``(N, 2)`` normalised coordinates ``(x/z, y/z)`` in the optical frame.

        Returns:
            ``(N, 2)`` raw (distorted) pixel coordinates.
        """
        n = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if n.shape[0] == 0:
            return n.copy()
        obj = np.concatenate([n, np.ones((n.shape[0], 1))], axis=1).reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.is_fisheye:
            out, _ = cv2.fisheye.projectPoints(obj, zero, zero, self.K, self._cv_distortion())
        else:
            out, _ = cv2.projectPoints(obj, zero, zero, self.K, self._cv_distortion())
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    def raw_to_rays(self, raw_px: NDArray[np.float64]) -> NDArray[np.float64]:
        """Unit viewing rays in the optical frame for raw pixels.

        Args:
            raw_px: ``(N, 2)`` raw pixel coordinates.

        Returns:
            ``(N, 3)`` unit vectors, optical frame (z forward).
        """
        und = self.undistort_pixels(raw_px)
        Kinv = np.linalg.inv(self.K)
        rays = np.concatenate([und, np.ones((und.shape[0], 1))], axis=1) @ Kinv.T
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)
