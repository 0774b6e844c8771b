"""Reference unscented update: the former ``(M, 7, 3)``-stack implementation of ``ukf``.

``ratkf_cli.estimation.ukf`` now works on component rows; these tests check that it gives
the same results as this direct transcription of the unscented transform, to rounding.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.kernel import StepResult
from ratkf_cli.estimation.observation import (
    check_intrinsics,
    check_pose,
    jacobian_from_projection,
)
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.records import (
    FLAG_CHEIRALITY_GUARD,
    FLAG_GATED,
    FLAG_NEGATIVE_DEPTH,
)
from ratkf_cli.estimation.ukf import merwe_weights
from ratkf_cli.geometry.pose import CameraPose


def _pose_jacobian(
    H: NDArray[np.floating], points_w: NDArray[np.floating], pivot_w: NDArray[np.floating]
) -> NDArray[np.floating]:
    """``pose_jacobian`` in the dtype of ``H`` (float64 or extended precision)."""
    a = points_w - pivot_w
    J = np.empty((H.shape[0], 2, 6), dtype=H.dtype)
    J[:, :, :3] = -H
    J[:, :, 3:] = np.cross(H, a[:, None, :])
    return J


def _cholesky3(A: NDArray[np.float64]) -> NDArray[np.float64]:
    """Lower Cholesky factors of ``(M, 3, 3)`` symmetric matrices, element-wise.

    Pivots are floored at ``1e-15 · trace`` so a semi-definite matrix gives a finite factor.
    """
    floor = 1e-15 * np.maximum(A[:, 0, 0] + A[:, 1, 1] + A[:, 2, 2], 1e-300)
    L = np.zeros_like(A)
    l00 = np.sqrt(np.maximum(A[:, 0, 0], floor))
    l10 = A[:, 1, 0] / l00
    l20 = A[:, 2, 0] / l00
    l11 = np.sqrt(np.maximum(A[:, 1, 1] - l10 * l10, floor))
    l21 = (A[:, 2, 1] - l20 * l10) / l11
    l22 = np.sqrt(np.maximum(A[:, 2, 2] - l20 * l20 - l21 * l21, floor))
    L[:, 0, 0], L[:, 1, 0], L[:, 2, 0] = l00, l10, l20
    L[:, 1, 1], L[:, 2, 1], L[:, 2, 2] = l11, l21, l22
    return L


def reference_ukf_update(
    positions_xyz: NDArray[np.float64],
    covariances: NDArray[np.float64],
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    pose: CameraPose,
    params: FilterParams,
    *,
    n_updates: NDArray[np.integer] | None = None,
    anchor_center_w: NDArray[np.float64] | None = None,
    anchor_axis_w: NDArray[np.float64] | None = None,
    pixel_var_px2: NDArray[np.float64] | None = None,
    obs_cov: NDArray[np.float64] | None = None,
) -> StepResult:
    """The (M, 7, 3)-stack implementation of ``ukf_batch_update`` before the component-row
    rewrite, kept as a reference: the same results up to rounding.

    Same arguments and result as :func:`~ratkf_cli.estimation.update.batch_update`
    (``r`` is 1 for an applied update, 0 otherwise); ``obs_cov`` ``(M, 2, 2)``, when given,
    replaces ``Rz`` (the pixel and pose noise) entirely, as filterpy's ``R`` does.
    """
    x = np.asarray(positions_xyz, dtype=np.float64)
    P = np.asarray(covariances, dtype=np.float64)
    z = np.asarray(z_px, dtype=np.float64)
    Kc = check_intrinsics(K)
    R, t, cov, pivot = check_pose(pose)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _ukf_update(
            x,
            P,
            z,
            Kc,
            R,
            t,
            cov,
            pivot,
            params,
            n_updates,
            anchor_center_w,
            anchor_axis_w,
            pixel_var_px2,
            obs_cov,
        )


def _ukf_update(
    x: NDArray[np.float64],
    P: NDArray[np.float64],
    z: NDArray[np.float64],
    Kc: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
    n_updates: NDArray[np.integer] | None,
    anchor_center_w: NDArray[np.float64] | None,
    anchor_axis_w: NDArray[np.float64] | None,
    pixel_var_px2: NDArray[np.float64] | None,
    obs_cov: NDArray[np.float64] | None,
) -> StepResult:
    M = x.shape[0]
    n = 3
    c, Wm, Wc = merwe_weights(n, params.ukf_alpha, params.ukf_beta, params.ukf_kappa)
    KR = Kc @ R.T
    a = R[:, 2]
    depth = (x - t) @ a
    ok = np.isfinite(depth) & (depth > params.min_depth_m)
    L = _cholesky3(c * P)  # (n + λ) P = L Lᵀ
    dev = np.concatenate((L, -L), axis=2).transpose(0, 2, 1)  # (M, 2n, 3): ±L_j
    # shrink the spread where a sigma point would not be in front of the camera
    floor = np.maximum(params.min_depth_m, params.guard_depth_fraction * depth)
    reach = np.abs(L.transpose(0, 2, 1) @ a).max(axis=1)  # max_j |a·L_j|
    room = depth - floor
    shrink = np.where(ok & (reach > room), room / np.where(reach > 0.0, reach, 1.0), 1.0)
    ok &= np.isfinite(shrink) & (shrink > 0.0)
    shrink = np.where(ok, shrink, 1.0)
    Xs = np.concatenate((x[:, None, :], x[:, None, :] + shrink[:, None, None] * dev), axis=1)
    ND = (Xs - t) @ KR.T  # (M, 2n+1, 3): (N1, N2, D)
    Dv = np.where(ok[:, None], ND[:, :, 2], 1.0)
    Y = ND[:, :, :2] / Dv[:, :, None]
    Y[:, 1:] = Y[:, :1] + (Y[:, 1:] - Y[:, :1]) / shrink[:, None, None]  # Y' = Y₀ + ΔY / c
    ybar = np.einsum("i,mik->mk", Wm, Y)
    dY = Y - ybar[:, None, :]
    Pyy = np.einsum("i,mik,mil->mkl", Wc, dY, dY)
    dX = np.concatenate((np.zeros((M, 1, 3)), dev), axis=1)  # X_i − x (full spread)
    Pxy = np.einsum("i,mik,mil->mkl", Wc, dX, dY)
    if obs_cov is not None:
        Rz = np.asarray(obs_cov)  # (keeps an extended-precision dtype)
    else:
        var: Any = float(params.pixel_sigma_px) ** 2 if pixel_var_px2 is None else pixel_var_px2
        Rz = np.zeros((M, 2, 2))
        Rz[:, 0, 0] = var
        Rz[:, 1, 1] = var
        if cov is not None:
            h0 = Y[:, 0]
            H = jacobian_from_projection(h0, 1.0 / Dv[:, 0], KR)
            J = _pose_jacobian(H, x, pivot)
            Rz = Rz + J @ cov @ J.transpose(0, 2, 1)
    S = Pyy + Rz
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    ok &= np.isfinite(det) & (det > 0.0)
    inv_det = 1.0 / np.where(ok, det, 1.0)
    Si = np.empty_like(S)
    Si[:, 0, 0] = S[:, 1, 1] * inv_det
    Si[:, 1, 1] = S[:, 0, 0] * inv_det
    Si[:, 0, 1] = -S[:, 0, 1] * inv_det
    Si[:, 1, 0] = -S[:, 1, 0] * inv_det
    delta = np.where(ok[:, None], z - ybar, 0.0)  # Δ = z − ȳ
    nis = np.einsum("mk,mkl,ml->m", delta, Si, delta)
    G = Pxy @ Si  # K = Pxy Pyy⁻¹
    gated = np.zeros(M, dtype=bool)
    if params.gate_nis is not None:
        eligible = (
            np.full(M, params.gate_min_updates == 0)
            if n_updates is None
            else np.asarray(n_updates) >= params.gate_min_updates
        )
        gated = ok & eligible & ~(nis <= params.gate_nis)
    applied = ok & ~gated
    xn = x + np.einsum("mkl,ml->mk", G, delta)  # x⁺ = x + K Δ
    Pn = P - G @ S @ G.transpose(0, 2, 1)  # P⁺ = P − K Pyy Kᵀ
    Pn = 0.5 * (Pn + Pn.transpose(0, 2, 1))
    finite = np.isfinite(xn).all(axis=1) & np.isfinite(Pn).all(axis=(1, 2))
    store = applied & finite
    x_out = np.where(store[:, None], xn, x)
    P_out = np.where(store[:, None, None], Pn, P)
    depth_after = (x_out - t) @ a
    behind = store & ~(depth_after > 0.0)
    diverged = ~ok | (applied & ~finite) | behind
    if anchor_center_w is not None and anchor_axis_w is not None:
        anchor_depth = ((x_out - anchor_center_w) * anchor_axis_w).sum(axis=1)
        diverged |= store & ~(anchor_depth > 0.0)
    flags = (
        (applied & (shrink < 1.0)).view(np.uint8) * np.uint8(FLAG_CHEIRALITY_GUARD)
        | gated.view(np.uint8) * np.uint8(FLAG_GATED)
        | (behind | (~ok & ~(depth > 0.0))).view(np.uint8) * np.uint8(FLAG_NEGATIVE_DEPTH)
    )
    var_depth = np.einsum("k,mkl,l->m", a, P_out, a)
    return StepResult(
        positions_xyz=x_out,
        covariances=P_out,
        applied=applied,
        diverged=diverged,
        innovation=delta,
        nis=np.where(ok, nis, 0.0),
        r_dims=np.ones((M, 2)),
        r=applied.astype(np.float64),
        depth_before=np.where(np.isfinite(depth), depth, 0.0),
        depth_after=depth_after,
        sigma_depth=np.sqrt(np.maximum(var_depth, 0.0)),
        flags=flags,
    )
