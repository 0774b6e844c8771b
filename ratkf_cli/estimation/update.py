"""One vectorised EKF / rational-corrected update of ``M`` Cartesian landmarks.

This is the numerical core of :class:`~ratkf_cli.estimation.bank.LandmarkFilterBank`, kept
as a pure function of arrays so tests can call it row by row and in a batch. Every
quantity is computed for all ``M`` landmarks at once with element-wise 2×2 / 3×3
arithmetic (no per-landmark Python loop, no ``np.linalg`` on stacks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.observation import check_intrinsics, check_pose
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.rational import rational_coefficients
from ratkf_cli.estimation.records import (
    FLAG_CHEIRALITY_GUARD,
    FLAG_CORRECTED,
    FLAG_GATED,
    FLAG_NEGATIVE_DEPTH,
)
from ratkf_cli.geometry.pose import CameraPose

__all__ = ["StepResult", "batch_update"]

#: Flat indices of the upper triangle of a 3×3 matrix: P00 P01 P02 P11 P12 P22.
_UPPER = np.array([0, 1, 2, 4, 5, 8])
#: For each of the 9 flat entries of a symmetric 3×3 matrix, its index in ``_UPPER``.
_FULL = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])


@dataclass(frozen=True, slots=True, eq=False)
class StepResult:
    """Result of :func:`batch_update` for ``M`` landmarks.

    Attributes:
        positions_xyz: ``(M, 3)`` state to store, world frame, metres: the updated state
            where the update was applied and finite, the prior state otherwise.
        covariances: ``(M, 3, 3)`` covariance to store, m² (same rule).
        applied: ``(M,)`` bool, the update was applied (not gated, well-posed). An applied
            update can still diverge (then ``diverged`` is set too).
        diverged: ``(M,)`` bool, the landmark must become ``STATUS_DIVERGED``: non-finite
            result, behind the current or the anchor camera after the update, or (not
            applied) too close to / behind the current camera or singular ``S`` before it.
        innovation: ``(M, 2)`` ``z − h`` before the update, pixels (0 when not defined).
        nis: ``(M,)`` ``Δᵀ S⁻¹ Δ`` (0 when not defined).
        r_dims: ``(M, 2)`` per-coordinate ``min(1, τ_i)`` (ones for the EKF).
        r: ``(M,)`` applied coefficient after the guard (0 when not applied).
        depth_before: ``(M,)`` optical ``z`` in the current camera before the update, m.
        depth_after: ``(M,)`` optical ``z`` of the stored state in the current camera, m.
        sigma_depth: ``(M,)`` ``sqrt(aᵀ P a)`` of the stored covariance, ``a`` the optical
            axis, metres.
        flags: ``(M,)`` uint8 ``FLAG_*`` bits.
    """

    positions_xyz: NDArray[np.float64]
    covariances: NDArray[np.float64]
    applied: NDArray[np.bool_]
    diverged: NDArray[np.bool_]
    innovation: NDArray[np.float64]
    nis: NDArray[np.float64]
    r_dims: NDArray[np.float64]
    r: NDArray[np.float64]
    depth_before: NDArray[np.float64]
    depth_after: NDArray[np.float64]
    sigma_depth: NDArray[np.float64]
    flags: NDArray[np.uint8]


def batch_update(
    positions_xyz: NDArray[np.float64],
    covariances: NDArray[np.float64],
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    pose: CameraPose,
    params: FilterParams,
    *,
    rational: bool,
    n_updates: NDArray[np.integer] | None = None,
    anchor_center_w: NDArray[np.float64] | None = None,
    anchor_axis_w: NDArray[np.float64] | None = None,
    pixel_var_px2: NDArray[np.float64] | None = None,
) -> StepResult:
    """Update ``M`` independent landmarks with one image (paper eq. 1–4 and 11).

    ``rational=False`` is the plain EKF (``r = 1``, no guard). ``rational=True`` scales the
    gain by ``r = min_i min(1, τ_i)`` (:func:`rational_coefficients`) and then applies the
    cheirality guard: when ``X + r s`` would be closer to the current image plane than
    ``max(min_depth_m, guard_depth_fraction · depth_before)``, ``r`` is shortened so that
    the point stops at that depth (``FLAG_CHEIRALITY_GUARD``). With isotropic pixel noise the
    paper's ``r`` alone never crosses the image plane (the root of a coordinate whose
    residual starts shrinking precedes the pole ``D = 0``; see the property tests), so in
    practice the guard only enforces the depth margin.

    The covariance is the paper's ``P⁺ = P − r G H P`` (not the Joseph form of ``Ω = r G``,
    which would be ``P − r(2 − r) G H P``), evaluated as ``(1 − r) P + r P_J`` with ``P_J``
    the Joseph form of the optimal-gain update: the same matrix, but it stays PSD in
    floating point for very informative updates.

    A landmark that is not in front of the current camera by more than ``min_depth_m``
    before the update, or whose ``S`` is singular or non-finite, is not updated and is
    reported as diverged.

    Landmarks with at least ``params.gate_min_updates`` previous updates whose NIS exceeds
    ``params.gate_nis`` are not updated (``FLAG_GATED``).

    Args:
        positions_xyz: ``(M, 3)`` prior means, world frame, metres.
        covariances: ``(M, 3, 3)`` prior covariances, m² (symmetric PSD, finite).
        z_px: ``(M, 2)`` undistorted observed pixels.
        K: ``(3, 3)`` intrinsics, pixels.
        pose: camera pose at the image (its covariance, if any, is added to the
            observation noise through :func:`pose_jacobian`).
        params: filter parameters.
        rational: apply the paper's correction and the cheirality guard.
        n_updates: ``(M,)`` updates applied so far (for the gate); ``None`` = all zero.
        anchor_center_w: ``(M, 3)`` centre of the camera that first saw each landmark; with
            ``anchor_axis_w`` (``(M, 3)`` its optical axis) enables the "behind the anchor
            camera" divergence test.
        anchor_axis_w: see ``anchor_center_w``.
        pixel_var_px2: ``(M,)`` white pixel-noise variance per landmark, px² (the
            tracker noise model of :func:`~ratkf_cli.estimation.noise.pixel_variance`);
            ``None`` = ``params.pixel_sigma_px²`` for every landmark.

    Returns:
        A :class:`StepResult`; never contains NaN or inf in the state to store.
    """
    x = np.asarray(positions_xyz, dtype=np.float64)
    P = np.asarray(covariances, dtype=np.float64)
    z = np.asarray(z_px, dtype=np.float64)
    M = x.shape[0]
    if x.shape != (M, 3) or P.shape != (M, 3, 3) or z.shape != (M, 2):
        raise ValueError(
            f"expected (M, 3), (M, 3, 3), (M, 2) arrays, got {x.shape!r}, {P.shape!r}, {z.shape!r}"
        )
    Kc = check_intrinsics(K)
    R, t, cov, pivot = check_pose(pose)
    # Non-finite intermediate values (overflow for absurd covariances) are detected and
    # handled below (the landmark is flagged, its last finite state kept): no warnings.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _update(x, P, z, Kc, R, t, cov, pivot, params, rational, n_updates,
                       anchor_center_w, anchor_axis_w, pixel_var_px2)


def _update(
    x: NDArray[np.float64],
    P: NDArray[np.float64],
    z: NDArray[np.float64],
    Kc: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
    rational: bool,
    n_updates: NDArray[np.integer] | None,
    anchor_center_w: NDArray[np.float64] | None,
    anchor_axis_w: NDArray[np.float64] | None,
    pixel_var_px2: NDArray[np.float64] | None = None,
) -> StepResult:
    M = x.shape[0]
    var_px: NDArray[np.float64] | float = (
        float(params.pixel_sigma_px) ** 2
        if pixel_var_px2 is None
        else np.asarray(pixel_var_px2, dtype=np.float64)
    )
    # Scalars of K Rᵀ (rows K_i Rᵀ), the optical axis a and the centre t.
    KR = Kc @ R.T
    (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = KR.tolist()
    a0, a1, a2 = R[:, 2].tolist()
    t0, t1, t2 = t.tolist()

    # Element-wise closed forms on contiguous (M,) component arrays.
    xc = np.ascontiguousarray(x.T)  # (3, M)
    Pc = np.ascontiguousarray(P.reshape(M, 9)[:, _UPPER].T)  # (6, M): P00 P01 P02 P11 P12 P22
    p00, p01, p02, p11, p12, p22 = Pc
    zu, zv = np.ascontiguousarray(z.T)
    d0 = xc[0] - t0
    d1 = xc[1] - t1
    d2 = xc[2] - t2
    Nu = k00 * d0 + k01 * d1 + k02 * d2  # N_i = K_i Rᵀ (X − t)
    Nv = k10 * d0 + k11 * d1 + k12 * d2
    D = k20 * d0 + k21 * d1 + k22 * d2  # D = K3 Rᵀ (X − t)
    depth = a0 * d0 + a1 * d1 + a2 * d2  # optical z in the current camera
    # A point at (or behind) the image plane has no usable projection: not updated.
    ok = (depth > params.min_depth_m) & (D > 0.0)
    inv_D = 1.0 / np.where(ok, D, 1.0)
    hu = Nu * inv_D  # h = (N1/D, N2/D)
    hv = Nv * inv_D
    # H = (1/D) [K1 − h_u K3; K2 − h_v K3] Rᵀ
    Hu0 = (k00 - hu * k20) * inv_D
    Hu1 = (k01 - hu * k21) * inv_D
    Hu2 = (k02 - hu * k22) * inv_D
    Hv0 = (k10 - hv * k20) * inv_D
    Hv1 = (k11 - hv * k21) * inv_D
    Hv2 = (k12 - hv * k22) * inv_D
    # P Hᵀ: columns pu (for u) and pv (for v)
    pu0 = p00 * Hu0 + p01 * Hu1 + p02 * Hu2
    pu1 = p01 * Hu0 + p11 * Hu1 + p12 * Hu2
    pu2 = p02 * Hu0 + p12 * Hu1 + p22 * Hu2
    pv0 = p00 * Hv0 + p01 * Hv1 + p02 * Hv2
    pv1 = p01 * Hv0 + p11 * Hv1 + p12 * Hv2
    pv2 = p02 * Hv0 + p12 * Hv1 + p22 * Hv2
    # Rz = σ² I + (H B) Σ (H B)ᵀ: pixel noise plus the pose covariance through B
    rz00: NDArray[np.float64] | float = var_px
    rz01: NDArray[np.float64] | float = 0.0
    rz11: NDArray[np.float64] | float = var_px
    if cov is not None:
        e0 = xc[0] - pivot[0]
        e1 = xc[1] - pivot[1]
        e2 = xc[2] - pivot[2]
        Jt = np.empty((6, 2 * M))  # (H B)ᵀ, columns u rows then v rows; see pose_jacobian
        Jt[0, :M], Jt[1, :M], Jt[2, :M] = -Hu0, -Hu1, -Hu2  # ∂h/∂δt = −H
        Jt[3, :M] = Hu1 * e2 - Hu2 * e1  # ∂h/∂δθ = H skew(X − pivot): rows H_i × (X − pivot)
        Jt[4, :M] = Hu2 * e0 - Hu0 * e2
        Jt[5, :M] = Hu0 * e1 - Hu1 * e0
        Jt[0, M:], Jt[1, M:], Jt[2, M:] = -Hv0, -Hv1, -Hv2
        Jt[3, M:] = Hv1 * e2 - Hv2 * e1
        Jt[4, M:] = Hv2 * e0 - Hv0 * e2
        Jt[5, M:] = Hv0 * e1 - Hv1 * e0
        SJt = cov @ Jt  # Σ (H B)ᵀ
        rz00 = var_px + (Jt[:, :M] * SJt[:, :M]).sum(axis=0)
        rz01 = (Jt[:, :M] * SJt[:, M:]).sum(axis=0)
        rz11 = var_px + (Jt[:, M:] * SJt[:, M:]).sum(axis=0)
    # S = H P Hᵀ + Rz   (paper eq. 1)
    s00 = Hu0 * pu0 + Hu1 * pu1 + Hu2 * pu2 + rz00
    s01 = Hu0 * pv0 + Hu1 * pv1 + Hu2 * pv2 + rz01
    s11 = Hv0 * pv0 + Hv1 * pv1 + Hv2 * pv2 + rz11
    det = s00 * s11 - s01 * s01
    ok &= np.isfinite(det) & (det > 0.0)
    inv_det = 1.0 / np.where(ok, det, 1.0)
    i00 = s11 * inv_det  # S⁻¹ (closed form, symmetric)
    i11 = s00 * inv_det
    i01 = -s01 * inv_det

    du = np.where(ok, zu - hu, 0.0)  # Δ = z − h
    dv = np.where(ok, zv - hv, 0.0)
    w0 = i00 * du + i01 * dv  # S⁻¹ Δ
    w1 = i01 * du + i11 * dv
    nis = du * w0 + dv * w1  # NIS = Δᵀ S⁻¹ Δ
    sx0 = pu0 * w0 + pv0 * w1  # s = G Δ = P Hᵀ S⁻¹ Δ
    sx1 = pu1 * w0 + pv1 * w1
    sx2 = pu2 * w0 + pv2 * w1
    ds = a0 * sx0 + a1 * sx1 + a2 * sx2  # depth change along the full step

    if rational:
        dD = k20 * sx0 + k21 * sx1 + k22 * sx2  # K3 Rᵀ s
        ru = rational_coefficients(zu, Nu, D, k00 * sx0 + k01 * sx1 + k02 * sx2, dD)
        rv = rational_coefficients(zv, Nv, D, k10 * sx0 + k11 * sx1 + k12 * sx2, dD)
        ru = np.where(ok, ru, 1.0)
        rv = np.where(ok, rv, 1.0)
        r = np.minimum(ru, rv)  # r = min_i min(1, τ_i)      (paper eq. 10, Algorithm 1)
        # Cheirality guard: keep depth(X + r s) ≥ floor, with 0 < floor < depth_before.
        floor = np.maximum(params.min_depth_m, params.guard_depth_fraction * depth)
        guarded = ok & (depth + r * ds < floor)
        r = np.where(guarded, (floor - depth) / np.where(guarded, ds, -1.0), r)
        r_dims = np.column_stack((ru, rv))
    else:
        guarded = np.zeros(M, dtype=bool)
        r = np.ones(M)
        r_dims = np.ones((M, 2))

    gated = np.zeros(M, dtype=bool)
    if params.gate_nis is not None:
        if n_updates is None:
            eligible = np.full(M, params.gate_min_updates == 0)
        else:
            eligible = np.asarray(n_updates) >= params.gate_min_updates
        gated = ok & eligible & ~(nis <= params.gate_nis)
    applied = ok & ~gated
    r = np.where(applied, r, 0.0)
    # (bit arithmetic on bool arrays: boolean-mask assignment is ~10× slower)
    flags = (
        (applied & (r < 1.0)).view(np.uint8) * np.uint8(FLAG_CORRECTED)
        | (applied & guarded).view(np.uint8) * np.uint8(FLAG_CHEIRALITY_GUARD)
        | gated.view(np.uint8) * np.uint8(FLAG_GATED)
    )

    # Ω = r G,  X⁺ = X + Ω Δ = X + r s                       (paper eq. 11)
    xn0 = xc[0] + r * sx0
    xn1 = xc[1] + r * sx1
    xn2 = xc[2] + r * sx2
    # G = P Hᵀ S⁻¹ (columns gu, gv)
    gu = (pu0 * i00 + pv0 * i01, pu1 * i00 + pv1 * i01, pu2 * i00 + pv2 * i01)
    gv = (pu0 * i01 + pv0 * i11, pu1 * i01 + pv1 * i11, pu2 * i01 + pv2 * i11)
    pu = (pu0, pu1, pu2)
    pv = (pv0, pv1, pv2)
    Pm = ((p00, p01, p02), (p01, p11, p12), (p02, p12, p22))
    # P⁺ = P − Ω H P = P − r G H P                                    (paper eq. 11)
    # is evaluated as (1 − r) P + r P_J, where P_J is the Joseph form of P − G H P:
    #   P_J = (I − G H) P (I − G H)ᵀ + G Rz Gᵀ = A P + (G Rz − A P Hᵀ) Gᵀ,  A P = P − G (P Hᵀ)ᵀ
    # For the optimal G both are the same matrix (G Rz − A P Hᵀ = 0 exactly), but P_J is
    # first-order insensitive to rounding in G = P Hᵀ S⁻¹, whose relative error grows with
    # cond(S); the plain P − G H P loses positive semi-definiteness when ‖H P Hᵀ‖ ≫ Rz
    # (measured: 1e-3 px noise). Loops run over the 3×3 entries, not over landmarks.
    AP = [[Pm[i][j] - gu[i] * pu[j] - gv[i] * pv[j] for j in range(3)] for i in range(3)]
    Hu = (Hu0, Hu1, Hu2)
    Hv = (Hv0, Hv1, Hv2)
    # α = (G Rz − A P Hᵀ)[:, 0], β = (G Rz − A P Hᵀ)[:, 1]  (rounding-level residues)
    alpha = [rz00 * gu[i] + rz01 * gv[i] - (AP[i][0] * Hu[0] + AP[i][1] * Hu[1] + AP[i][2] * Hu[2])
             for i in range(3)]
    beta = [rz01 * gu[i] + rz11 * gv[i] - (AP[i][0] * Hv[0] + AP[i][1] * Hv[1] + AP[i][2] * Hv[2])
            for i in range(3)]
    one_minus_r = 1.0 - r
    q00, q01, q02, q11, q12, q22 = (
        one_minus_r * Pm[i][j] + r * (AP[i][j] + alpha[i] * gu[j] + beta[i] * gv[j])
        for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    )  # (1 − r) P + r P_J; upper triangle, mirrored below: symmetric by construction

    finite = np.isfinite(xn0 + xn1 + xn2 + q00 + q01 + q02 + q11 + q12 + q22)
    store = applied & finite
    x_out = np.empty((M, 3))
    x_out[:, 0] = np.where(store, xn0, xc[0])
    x_out[:, 1] = np.where(store, xn1, xc[1])
    x_out[:, 2] = np.where(store, xn2, xc[2])
    Pu = np.empty((6, M))
    for k, (new, old) in enumerate(zip((q00, q01, q02, q11, q12, q22), Pc, strict=True)):
        Pu[k] = np.where(store, new, old)  # 6 components, not a per-landmark loop
    P_out = Pu[_FULL].T.reshape(M, 3, 3)
    depth_after = a0 * (x_out[:, 0] - t0) + a1 * (x_out[:, 1] - t1) + a2 * (x_out[:, 2] - t2)
    behind = store & ~(depth_after > 0.0)
    diverged = ~ok | (applied & ~finite) | behind
    if anchor_center_w is not None and anchor_axis_w is not None:
        ac = np.asarray(anchor_center_w, dtype=np.float64)
        aa = np.asarray(anchor_axis_w, dtype=np.float64)
        anchor_depth = ((x_out - ac) * aa).sum(axis=1)
        diverged |= store & ~(anchor_depth > 0.0)
    flags |= (behind | (~ok & ~(depth > 0.0))).view(np.uint8) * np.uint8(FLAG_NEGATIVE_DEPTH)

    # aᵀ P⁺ a
    var_depth = (
        a0 * a0 * Pu[0]
        + a1 * a1 * Pu[3]
        + a2 * a2 * Pu[5]
        + 2.0 * (a0 * a1 * Pu[1] + a0 * a2 * Pu[2] + a1 * a2 * Pu[4])
    )
    return StepResult(
        positions_xyz=x_out,
        covariances=P_out,
        applied=applied,
        diverged=diverged,
        innovation=np.column_stack((du, dv)),
        nis=nis,
        r_dims=r_dims,
        r=r,
        depth_before=depth,
        depth_after=depth_after,
        sigma_depth=np.sqrt(np.maximum(var_depth, 0.0)),
        flags=flags,
    )
