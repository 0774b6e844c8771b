"""Pinhole observation model of a world point and its Jacobians.

Notation (DESIGN.md, "The estimator"): camera rotation ``R`` (camera → world), centre
``t``, intrinsics ``K`` with rows ``K1 K2 K3``; ``q = Rᵀ (X − t)``,
``N_i = K_i·q`` and ``D = K3·q`` (both linear in ``X``), ``h = (N1/D, N2/D)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.geometry.pose import CameraPose

__all__ = [
    "CheckedPose",
    "check_intrinsics",
    "check_pose",
    "jacobian_from_projection",
    "observation_model",
    "pose_jacobian",
]


def _all_finite(a: NDArray[np.float64]) -> bool:
    """Whether every value of a small array (a pose, ``K``) is finite: as Python floats,
    a fraction of the cost of ``np.isfinite(a).all()`` on a few dozen values."""
    return all(map(math.isfinite, a.ravel().tolist()))


def check_intrinsics(K: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``K`` as a ``(3, 3)`` float64 array; ValueError when it is not finite/3×3."""
    K_a = np.asarray(K, dtype=np.float64)
    if K_a.shape != (3, 3) or not _all_finite(K_a):
        raise ValueError(f"K must be a finite (3, 3) matrix, got shape {K_a.shape!r}")
    return K_a


#: ``(R (3, 3), t (3,), Σ (6, 6) or None, pivot (3,))``, float64: a checked pose.
CheckedPose = tuple[
    NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None, NDArray[np.float64]
]


def check_pose(pose: CameraPose) -> CheckedPose:
    """Validate a pose; return ``(R (3,3), t (3,), Σ (6,6) or None, pivot (3,))`` as float64."""
    R = np.asarray(pose.rotation_wc, dtype=np.float64)
    t = np.asarray(pose.center_w, dtype=np.float64).reshape(-1)
    pivot = np.asarray(pose.pivot_w, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,) or pivot.shape != (3,):
        raise ValueError(
            f"pose at {pose.stamp_ns} ns: rotation must be (3, 3), centre and pivot (3,), "
            f"got {R.shape!r}, {t.shape!r}, {pivot.shape!r}"
        )
    if not (_all_finite(R) and _all_finite(t) and _all_finite(pivot)):
        raise ValueError(f"pose at {pose.stamp_ns} ns is not finite")
    cov: NDArray[np.float64] | None = None
    if pose.covariance is not None:
        cov = np.asarray(pose.covariance, dtype=np.float64)
        if cov.shape != (6, 6) or not _all_finite(cov):
            raise ValueError(
                f"pose at {pose.stamp_ns} ns: covariance must be a finite (6, 6) matrix, "
                f"got shape {cov.shape!r}"
            )
    return R, t, cov, pivot


def jacobian_from_projection(
    h_px: NDArray[np.float64], inv_denom: NDArray[np.float64], KR: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Projection Jacobian from an already computed projection.

    ``H = (1/D) [K1 − h_u K3; K2 − h_v K3] Rᵀ``.

    Args:
        h_px: ``(M, 2)`` predicted pixels.
        inv_denom: ``(M,)`` ``1 / D``, 1/metres.
        KR: ``(3, 3)`` ``K Rᵀ`` of one camera, or ``(M, 3, 3)`` one per point (its rows
            are ``K_i Rᵀ``).

    Returns:
        ``(M, 2, 3)`` ``∂h/∂X``, pixels per metre.
    """
    # H = (1/D) [K1 − h_u K3; K2 − h_v K3] Rᵀ
    return (KR[..., :2, :] - h_px[:, :, None] * KR[..., 2:3, :]) * inv_denom[:, None, None]


def observation_model(
    points_w: NDArray[np.float64], K: NDArray[np.float64], pose: CameraPose
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Predicted pixels and their Jacobian with respect to the world point.

    Args:
        points_w: ``(M, 3)`` world points, metres (in front of the camera: ``D ≠ 0``).
        K: ``(3, 3)`` intrinsics, pixels.
        pose: camera pose.

    Returns:
        ``h`` ``(M, 2)`` pixels and ``H = ∂h/∂X`` ``(M, 2, 3)`` pixels per metre.
    """
    K_a = check_intrinsics(K)
    R, t, _, _ = check_pose(pose)
    KR = K_a @ R.T
    ND = (np.asarray(points_w, dtype=np.float64) - t) @ KR.T  # (N1, N2, D) = K Rᵀ (X − t)
    inv_D = 1.0 / ND[:, 2]
    h = ND[:, :2] * inv_D[:, None]
    return h, jacobian_from_projection(h, inv_D, KR)


def pose_jacobian(
    H: NDArray[np.float64], points_w: NDArray[np.float64], pivot_w: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Jacobian of the predicted pixels with respect to a perturbation of the camera pose.

    The perturbation is the one of :class:`CameraPose`: a world-frame translation ``δt``
    then a rotation ``δθ`` applied on the left about ``pivot_w``. The perturbed camera
    (``R' = exp(δθ) R``, ``t' = pivot + exp(δθ)(t − pivot) + δt``) sees the point at::

        q' = R'ᵀ (X − t') ≈ q + Rᵀ (−δt + skew(X − pivot) δθ)

    so ``∂h/∂(δt, δθ) = H B`` with ``B = [−I₃, skew(X − pivot)]`` (3×6). Row ``i`` of
    ``H skew(a)`` is ``H_i × a``.

    Args:
        H: ``(M, 2, 3)`` ``∂h/∂X``, pixels per metre.
        points_w: ``(M, 3)`` world points, metres.
        pivot_w: ``(3,)`` pivot of the rotation perturbation (or ``(M, 3)``, one per row),
            metres.

    Returns:
        ``(M, 2, 6)`` Jacobian: pixels per metre (``δt``), then pixels per radian (``δθ``).
    """
    a = np.asarray(points_w, dtype=np.float64) - np.asarray(pivot_w, dtype=np.float64)
    J = np.empty((H.shape[0], 2, 6))
    J[:, :, :3] = -H  # ∂h/∂δt = −H
    J[:, :, 3:] = np.cross(H, a[:, None, :])  # ∂h/∂δθ = H skew(X − pivot)
    return J
