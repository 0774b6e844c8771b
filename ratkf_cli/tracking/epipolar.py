"""The epipolar gate of descriptor matching: which pairs of sightings the known poses allow.

A track last seen at pixel ``x_a`` in image *a* may match keypoint ``x_b`` of image *b* only
when ``x_b`` lies near the epipolar line of ``x_a`` and in front of both cameras. The gate
is a chi-square test on the point-to-line distance ``d`` (pixels) with variance

    σ_a² + σ_b² + J Σ_rel Jᵀ

where ``σ_a``, ``σ_b`` are the keypoints' pixel noise and ``J`` is the derivative of ``d``
with respect to a perturbation of pose *b* (``δt`` m, ``δθ`` rad, the rotation turning about
the pose source's pivot, as :class:`~ratkf_cli.geometry.pose.CameraPose` defines its
covariance), taken per track at the point of its epipolar line nearest to its own pixel (one
evaluation per track, not per pair). ``Σ_rel`` is the relative pose uncertainty: the growth
``Σ_b − Σ_a`` when the covariance grows between the two images (odometry: only the drift in
between is relative error), else ``Σ_a + Σ_b`` (independent errors, e.g. motion capture); no
covariance: 0. With no translation between the poses (a robot standing still, a pure
rotation) the line degenerates and the gate is on the distance to the rotated point ``K R
K⁻¹ x_a``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.geometry.pose import CameraPose

__all__ = ["epipolar_gate", "in_front", "relative_covariance"]

#: Below this baseline (m) the epipolar line degenerates: the rotation-only test is used.
MIN_BASELINE_M = 1e-6


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def relative_covariance(a: CameraPose, b: CameraPose) -> NDArray[np.float64] | None:
    """``(6, 6)`` uncertainty of pose *b* relative to pose *a* (see the module docstring),
    or ``None`` when neither pose has a covariance."""
    if a.covariance is None and b.covariance is None:
        return None
    ca = a.covariance if a.covariance is not None else np.zeros((6, 6))
    cb = b.covariance if b.covariance is not None else np.zeros((6, 6))
    growth = cb - ca
    if np.linalg.eigvalsh(0.5 * (growth + growth.T)).min() >= -1e-12 and np.trace(growth) > 0:
        return growth
    return ca + cb


def _perturbed(b: CameraPose, delta: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """``(R_wc, c_w)`` of pose *b* moved by ``delta = (δt, δθ)`` about its pivot."""
    import cv2

    rot, _ = cv2.Rodrigues(delta[3:].reshape(3, 1))
    center = b.pivot_w + rot @ (b.center_w - b.pivot_w) + delta[:3]
    return rot @ b.rotation_wc, center


def _relative(
    rot_a: NDArray, c_a: NDArray, rot_b: NDArray, c_b: NDArray
) -> tuple[NDArray, NDArray]:
    """``(R, t)`` taking camera *a* coordinates to camera *b* coordinates."""
    return rot_b.T @ rot_a, rot_b.T @ (c_a - c_b)


def _distance(
    R: NDArray, t: NDArray, K: NDArray, Kinv: NDArray, ha: NDArray, hb: NDArray
) -> NDArray[np.float64]:
    """``(T, N)`` signed distance (px) of each ``hb`` to the epipolar line of each ``ha``
    (homogeneous pixels); with no baseline, the distance to the rotated point."""
    if np.linalg.norm(t) < MIN_BASELINE_M:
        pred = ha @ (K @ R @ Kinv).T
        pred = pred[:, :2] / pred[:, 2:3]
        return np.sqrt((pred[:, 0:1] - hb[None, :, 0]) ** 2 + (pred[:, 1:2] - hb[None, :, 1]) ** 2)
    F = Kinv.T @ _skew(t) @ R @ Kinv
    lines = ha @ F.T  # (T, 3): the line in image b of each point of image a
    lines /= np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-12)[:, None]
    return lines @ hb.T


def _in_front(R: NDArray, t: NDArray, Kinv: NDArray, ha: NDArray, hb: NDArray) -> NDArray[np.bool_]:
    """``(P,)`` whether each pair ``(ha[p], hb[p])`` triangulates in front of both cameras
    (or at infinity: parallel rays); from ``λ_b f_b − λ_a R f_a = t``."""
    rfa = ha @ (R @ Kinv).T
    fb = hb @ Kinv.T
    cross = np.cross(rfa, fb)
    c2 = np.einsum("pk,pk->p", cross, cross)
    lam_a = -np.einsum("pk,pk->p", np.cross(t, fb), cross)
    lam_b = -np.einsum("pk,pk->p", np.cross(t, rfa), cross)
    return (c2 < 1e-10) | ((lam_a > 0) & (lam_b > 0))


def epipolar_gate(
    a: CameraPose,
    b: CameraPose,
    K: NDArray[np.float64],
    xa: NDArray[np.float64],
    xb: NDArray[np.float64],
    sigma_a: NDArray[np.float64],
    sigma_b: NDArray[np.float64],
    chi2: float,
) -> NDArray[np.bool_]:
    """Which pairs of sightings the epipolar line allows (see the module docstring; the
    cheirality test is :func:`in_front`, for the few pairs that match).

    Args:
        a: pose of the image where the tracks were last seen.
        b: pose of the current image.
        K: ``(3, 3)`` camera matrix of the undistorted pixels.
        xa: ``(T, 2)`` undistorted pixels of the tracks in image *a*.
        xb: ``(N, 2)`` undistorted pixels of the keypoints of image *b*.
        sigma_a: ``(T,)`` pixel noise of the tracks' sightings, px.
        sigma_b: ``(N,)`` pixel noise of the keypoints, px.
        chi2: gate on ``d² / variance`` (one degree of freedom; 9 is 3 sigma).

    Returns:
        ``(T, N)`` bool, True where the pair may match.
    """
    ha = np.hstack([xa, np.ones((xa.shape[0], 1))])
    hb = np.hstack([xb, np.ones((xb.shape[0], 1))])
    Kinv = np.linalg.inv(K)
    R, t = _relative(a.rotation_wc, a.center_w, b.rotation_wc, b.center_w)
    d = _distance(R, t, K, Kinv, ha, hb)
    var = sigma_a[:, None] ** 2 + sigma_b[None, :] ** 2
    cov = relative_covariance(a, b)
    if cov is not None:
        var = var + _pose_variance(a, b, cov, K, Kinv, ha)[:, None]
    return d * d <= chi2 * var


def _pose_variance(
    a: CameraPose,
    b: CameraPose,
    cov: NDArray[np.float64],
    K: NDArray[np.float64],
    Kinv: NDArray[np.float64],
    ha: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``(T,)`` variance (px²) of the line distance from the pose uncertainty ``cov``:
    pose *b* moved by one standard deviation along each principal direction, the
    distance change taken at the point of each track's epipolar line nearest to the
    track's own pixel (where its match lies for moderate motion)."""
    R, t = _relative(a.rotation_wc, a.center_w, b.rotation_wc, b.center_w)
    near = _nearest_on_line(R, t, K, Kinv, ha)
    base = _pair_distance(R, t, K, Kinv, ha, near)
    var = np.zeros(ha.shape[0])
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    for k in np.nonzero(w > 1e-18)[0]:
        rot_b, c_b = _perturbed(b, v[:, k] * np.sqrt(w[k]))
        Rk, tk = _relative(a.rotation_wc, a.center_w, rot_b, c_b)
        var += (_pair_distance(Rk, tk, K, Kinv, ha, near) - base) ** 2
    return var


def _pair_distance(
    R: NDArray, t: NDArray, K: NDArray, Kinv: NDArray, ha: NDArray, hb: NDArray
) -> NDArray[np.float64]:
    """``(P,)`` what :func:`_distance` gives for the pairs ``(ha[p], hb[p])``."""
    if np.linalg.norm(t) < MIN_BASELINE_M:
        pred = ha @ (K @ R @ Kinv).T
        return np.linalg.norm(pred[:, :2] / pred[:, 2:3] - hb[:, :2], axis=1)
    lines = ha @ (Kinv.T @ _skew(t) @ R @ Kinv).T
    lines /= np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-12)[:, None]
    return np.einsum("pk,pk->p", lines, hb)


def _nearest_on_line(
    R: NDArray, t: NDArray, K: NDArray, Kinv: NDArray, ha: NDArray
) -> NDArray[np.float64]:
    """``(T, 3)`` homogeneous point of each track's epipolar line nearest to its pixel."""
    if np.linalg.norm(t) < MIN_BASELINE_M:
        pred = ha @ (K @ R @ Kinv).T
        return pred / pred[:, 2:3]
    lines = ha @ (Kinv.T @ _skew(t) @ R @ Kinv).T
    lines /= np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-12)[:, None]
    off = np.einsum("pk,pk->p", lines, ha)
    near = ha.copy()
    near[:, :2] -= off[:, None] * lines[:, :2]
    return near


def in_front(
    a: CameraPose,
    b: CameraPose,
    K: NDArray[np.float64],
    xa: NDArray[np.float64],
    xb: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """``(P,)`` whether each pair ``(xa[p], xb[p])`` (undistorted px) triangulates in front
    of both cameras, or at infinity (parallel rays); all True without a baseline."""
    R, t = _relative(a.rotation_wc, a.center_w, b.rotation_wc, b.center_w)
    if np.linalg.norm(t) < MIN_BASELINE_M:
        return np.ones(xa.shape[0], dtype=bool)
    ha = np.hstack([xa, np.ones((xa.shape[0], 1))])
    hb = np.hstack([xb, np.ones((xb.shape[0], 1))])
    return _in_front(R, t, np.linalg.inv(K), ha, hb)
