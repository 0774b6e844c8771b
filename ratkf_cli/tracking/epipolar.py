"""The epipolar gate of descriptor matching: which pairs of sightings the known poses allow.

A track last seen at pixel ``x_a`` in image *a* may match keypoint ``x_b`` of image *b* only
when ``x_b`` lies near the epipolar line of ``x_a`` and in front of both cameras. The gate
is a chi-square test on the point-to-line distance ``d`` (pixels) with variance

    σ_a² + σ_b² + J Σ_rel Jᵀ

where ``σ_a``, ``σ_b`` are the keypoints' pixel noise and ``J`` is the derivative of ``d``
with respect to a perturbation of pose *b* (``δt`` m, ``δθ`` rad, the rotation turning about
the pose source's pivot, as :class:`~ratkf_cli.geometry.pose.CameraPose` defines its
covariance), taken per track at the point of its epipolar line nearest to its own pixel (one
evaluation per track, not per pair). Tracks last seen in different images are gated in one
vectorised call (one pose *a* per track, by index). ``Σ_rel`` is the relative pose
uncertainty: the growth ``Σ_b − Σ_a`` when the covariance grows between the two images
(odometry: only the drift in between is relative error), else ``Σ_a + Σ_b`` (independent
errors, e.g. motion capture); no covariance: 0. With no translation between the poses (a
robot standing still, a pure rotation) the line degenerates and the gate is on the distance
to the rotated point ``K R K⁻¹ x_a``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.geometry.transforms import skew

__all__ = ["epipolar_gate", "in_front", "relative_covariance"]

#: Below this baseline (m) the epipolar line degenerates: the rotation-only test is used.
MIN_BASELINE_M = 1e-6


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


def _maps(
    rot_a: NDArray, c_a: NDArray, rot_b: NDArray, c_b: NDArray, K: NDArray, Kinv: NDArray
) -> tuple[NDArray, NDArray]:
    """Per pose pair (leading axes broadcast): the fundamental matrix ``(..., 3, 3)``, or
    for a pair without baseline the rotation homography ``K R K⁻¹``; and which is which."""
    rot_bt = np.swapaxes(rot_b, -1, -2)
    R = rot_bt @ rot_a
    t = np.einsum("...ij,...j->...i", rot_bt, c_a - c_b)
    still = np.linalg.norm(t, axis=-1) < MIN_BASELINE_M
    F = Kinv.T @ skew(t) @ R @ Kinv
    H = K @ R @ Kinv
    return np.where(still[..., None, None], H, F), still


def _lines(M: NDArray, still: NDArray, ha: NDArray) -> NDArray:
    """``(..., 3)``: unit-normal epipolar lines ``M ha``, or the rotated points (``still``)."""
    out = np.einsum("...ij,...j->...i", M, ha)
    norm = np.where(still, out[..., 2], np.hypot(out[..., 0], out[..., 1]))
    norm = np.where(np.abs(norm) < 1e-12, 1e-12, norm)
    return out / norm[..., None]


def _pose_errors(a: Sequence[CameraPose], b: CameraPose) -> NDArray[np.float64]:
    """``(G, 6, 6)`` columns: one standard deviation of pose *b* relative to each pose *a*
    along each principal direction (``δt`` m, ``δθ`` rad); zeros without covariance."""
    steps = np.zeros((len(a), 6, 6))
    for g, pose in enumerate(a):
        cov = relative_covariance(pose, b)
        if cov is not None:
            w, v = np.linalg.eigh(0.5 * (cov + cov.T))
            steps[g] = v * np.sqrt(np.maximum(w, 0.0))
    return steps


def epipolar_gate(
    a: Sequence[CameraPose],
    which: NDArray[np.intp],
    b: CameraPose,
    K: NDArray[np.float64],
    xa: NDArray[np.float64],
    xb: NDArray[np.float64],
    sigma_a: NDArray[np.float64],
    sigma_b: NDArray[np.float64],
    chi2: float,
) -> NDArray[np.bool_]:
    """Which pairs of sightings the epipolar lines allow (see the module docstring; the
    cheirality test is :func:`in_front`, for the few pairs that match).

    Args:
        a: the poses of the images where the tracks were seen.
        which: ``(T,)`` index into ``a`` of each track's image.
        b: pose of the current image.
        K: ``(3, 3)`` camera matrix of the undistorted pixels.
        xa: ``(T, 2)`` undistorted pixels of the tracks in their images.
        xb: ``(N, 2)`` undistorted pixels of the keypoints of image *b*.
        sigma_a: ``(T,)`` pixel noise of the tracks' sightings, px.
        sigma_b: ``(N,)`` pixel noise of the keypoints, px.
        chi2: gate on ``d² / variance`` (one degree of freedom; 9 is 3 sigma).

    Returns:
        ``(T, N)`` bool, True where the pair may match.
    """
    Kinv = np.linalg.inv(K)
    ha = np.hstack([xa, np.ones((xa.shape[0], 1))])
    hb = np.hstack([xb, np.ones((xb.shape[0], 1))])
    rot_a = np.array([p.rotation_wc for p in a]).reshape(-1, 3, 3)
    c_a = np.array([p.center_w for p in a]).reshape(-1, 3)
    M, still = _maps(rot_a, c_a, b.rotation_wc, b.center_w, K, Kinv)
    lines = _lines(M[which], still[which], ha)  # (T, 3)
    moving = ~still[which]
    hb32 = hb.T.astype(np.float32)
    if moving.all():
        d = lines.astype(np.float32) @ hb32
    else:
        d = np.empty((xa.shape[0], xb.shape[0]), dtype=np.float32)
        d[moving] = lines[moving].astype(np.float32) @ hb32
        pred = lines[~moving]
        d[~moving] = np.hypot(pred[:, 0:1] - hb[:, 0], pred[:, 1:2] - hb[:, 1])
    # d² <= chi2 (σ_a² + σ_b² + pose variance), with one (T, N) temporary
    row = sigma_a**2
    steps = _pose_errors(a, b)
    if steps.any():
        row = row + _pose_variance(rot_a, c_a, b, steps, K, Kinv, M, still, which, ha)
    np.square(d, out=d)
    d -= (chi2 * sigma_b**2).astype(np.float32)[None, :]
    return d <= (chi2 * row).astype(np.float32)[:, None]


def _pose_variance(
    rot_a: NDArray,
    c_a: NDArray,
    b: CameraPose,
    steps: NDArray,
    K: NDArray,
    Kinv: NDArray,
    M: NDArray,
    still: NDArray,
    which: NDArray[np.intp],
    ha: NDArray,
) -> NDArray[np.float64]:
    """``(T,)`` variance (px²) of each track's line distance from the pose errors
    ``steps`` ``(G, 6, 6)``: pose *b* moved along each column, the distance taken at the
    point of the track's epipolar line nearest to its pixel (0 before the move)."""
    delta = np.swapaxes(steps, 1, 2)  # (G, 6 directions, 6 components)
    from scipy.spatial.transform import Rotation  # on first use: keeps it off start-up

    turn = Rotation.from_rotvec(delta[..., 3:].reshape(-1, 3)).as_matrix().reshape(-1, 6, 3, 3)
    rot_b = turn @ b.rotation_wc
    c_b = b.pivot_w + np.einsum("gkij,j->gki", turn, b.center_w - b.pivot_w) + delta[..., :3]
    Mk, still_k = _maps(rot_a[:, None], c_a[:, None], rot_b, c_b, K, Kinv)  # (G, 6, ...)
    base = _lines(M[which], still[which], ha)
    moving = ~still[which]
    near = ha.copy()  # nearest point of the line to the pixel, or the rotated point
    off = np.einsum("tk,tk->t", base, ha)
    near[moving, :2] -= off[moving, None] * base[moving, :2]
    near[~moving] = base[~moving]
    moved = _lines(Mk[which], still_k[which], ha[:, None, :])  # (T, 6, 3)
    line_d = np.einsum("tki,ti->tk", moved, near)
    point_d = np.hypot(moved[..., 0] - near[:, None, 0], moved[..., 1] - near[:, None, 1])
    dist = np.where(still_k[which], point_d, line_d)
    return np.einsum("tk,tk->t", dist, dist)


def in_front(
    a: Sequence[CameraPose],
    which: NDArray[np.intp],
    b: CameraPose,
    K: NDArray[np.float64],
    xa: NDArray[np.float64],
    xb: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """``(P,)`` whether each pair ``(xa[p], xb[p])`` (undistorted px; ``xa[p]`` seen from
    ``a[which[p]]``) triangulates in front of both cameras, or at infinity (parallel rays,
    or no baseline); from ``λ_b f_b − λ_a R f_a = t``."""
    Kinv = np.linalg.inv(K)
    rot_a = np.array([p.rotation_wc for p in a]).reshape(-1, 3, 3)[which]
    c_a = np.array([p.center_w for p in a]).reshape(-1, 3)[which]
    R = b.rotation_wc.T @ rot_a
    t = (c_a - b.center_w) @ b.rotation_wc
    rfa = np.einsum("pij,pj->pi", R, np.hstack([xa, np.ones((xa.shape[0], 1))]) @ Kinv.T)
    fb = np.hstack([xb, np.ones((xb.shape[0], 1))]) @ Kinv.T
    cross = np.cross(rfa, fb)
    c2 = np.einsum("pk,pk->p", cross, cross)
    lam_a = -np.einsum("pk,pk->p", np.cross(t, fb), cross)
    lam_b = -np.einsum("pk,pk->p", np.cross(t, rfa), cross)
    still = np.linalg.norm(t, axis=1) < MIN_BASELINE_M
    return still | (c2 < 1e-10) | ((lam_a > 0) & (lam_b > 0))
