"""Anchored inverse-depth landmarks (``idp``) and their rational correction (``idp-rational``).

State ``y = (α, β, ρ)`` in the camera that first saw the landmark (the anchor: rotation
``R0``, centre ``c0``): ``m = (α, β, 1)`` is the viewing ray scaled to optical ``z = 1``
and ``ρ`` the inverse of the optical depth, so ``X = c0 + R0 m / ρ``.

In the current camera (``R``, ``t``) the point is seen along ``g = ρ Rᵀ (X − t)``::

    g = A m + ρ b,   A = Rᵀ R0,  b = Rᵀ (c0 − t)           (DESIGN.md, "The estimator")

which is *affine* in ``y``: ``(N1, N2, D) = K g = C y + o`` with ``C = K [A₀ A₁ b]``
(``A_j`` the columns of ``A``) and ``o = K A₂``. The prediction ``h = (N1/D, N2/D)`` is
again linear over linear, so the paper's coefficient (eq. 12/15) applies unchanged with
``dN_i = C_i s`` and ``dD = C_3 s`` (``idp-rational``); ``idp`` is the plain EKF in
``y``. As in Cartesian coordinates the update is element-wise over landmarks.

For output, ``y`` is converted to ``X`` with its covariance ``J P Jᵀ``,
``J = ∂X/∂y = [R0₀/ρ, R0₁/ρ, −R0 m/ρ²]`` (:func:`idp_to_xyz`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.bank import LandmarkFilterBank
from ratkf_cli.estimation.noise import initial_ray_noise, pixel_variance
from ratkf_cli.estimation.observation import check_intrinsics, check_pose
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.rational import rational_coefficients
from ratkf_cli.estimation.records import (
    FLAG_CHEIRALITY_GUARD,
    FLAG_CORRECTED,
    FLAG_GATED,
    FLAG_NEGATIVE_DEPTH,
)
from ratkf_cli.estimation.update import StepResult
from ratkf_cli.geometry.pose import CameraPose

__all__ = ["IdpFilterBank", "idp_batch_update", "idp_to_xyz", "xyz_to_idp"]

#: Smallest inverse depth used to convert to Cartesian output, 1/m (a point 10⁶ m away):
#: keeps the table finite for a landmark estimated at infinity.
MIN_OUTPUT_RHO = 1e-6


def idp_to_xyz(
    y: NDArray[np.float64],
    P: NDArray[np.float64],
    R0: NDArray[np.float64],
    c0: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cartesian points and covariances of inverse-depth landmarks.

    Args:
        y: ``(M, 3)`` ``(α, β, ρ)``.
        P: ``(M, 3, 3)`` covariance of ``y``.
        R0: ``(M, 3, 3)`` anchor rotations (camera → world).
        c0: ``(M, 3)`` anchor centres, metres.

    Returns:
        ``X = c0 + R0 m / ρ`` ``(M, 3)`` and ``J P Jᵀ`` ``(M, 3, 3)`` with
        ``J = [R0₀/ρ, R0₁/ρ, −R0 m/ρ²]``; ``ρ`` is clamped to at least
        :data:`MIN_OUTPUT_RHO` so both are finite.
    """
    rho = np.maximum(y[:, 2], MIN_OUTPUT_RHO)
    m = np.column_stack((y[:, 0], y[:, 1], np.ones(y.shape[0])))
    ray = np.einsum("mij,mj->mi", R0, m)  # R0 m
    X = c0 + ray / rho[:, None]
    J = np.empty_like(R0)
    J[:, :, 0] = R0[:, :, 0] / rho[:, None]
    J[:, :, 1] = R0[:, :, 1] / rho[:, None]
    J[:, :, 2] = -ray / (rho * rho)[:, None]
    Px = J @ P @ J.transpose(0, 2, 1)
    return X, 0.5 * (Px + Px.transpose(0, 2, 1))


def xyz_to_idp(
    X: NDArray[np.float64], R0: NDArray[np.float64], c0: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``y = (qx/qz, qy/qz, 1/qz)`` of world points, ``q = R0ᵀ (X − c0)``, and ``∂y/∂X``.

    Returns:
        ``y`` ``(M, 3)`` and the Jacobian ``(M, 3, 3)``.
    """
    q = np.einsum("mji,mj->mi", R0, X - c0)
    iz = 1.0 / q[:, 2]
    y = np.column_stack((q[:, 0] * iz, q[:, 1] * iz, iz))
    Jq = np.zeros((X.shape[0], 3, 3))
    Jq[:, 0, 0] = iz
    Jq[:, 0, 2] = -q[:, 0] * iz * iz
    Jq[:, 1, 1] = iz
    Jq[:, 1, 2] = -q[:, 1] * iz * iz
    Jq[:, 2, 2] = -iz * iz
    return y, Jq @ R0.transpose(0, 2, 1)


def idp_batch_update(
    y: NDArray[np.float64],
    Py: NDArray[np.float64],
    R0: NDArray[np.float64],
    c0: NDArray[np.float64],
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    pose: CameraPose,
    params: FilterParams,
    *,
    rational: bool,
    n_updates: NDArray[np.integer] | None = None,
    pixel_var_px2: NDArray[np.float64] | None = None,
) -> StepResult:
    """Update ``M`` inverse-depth landmarks with one image (EKF or rational, in ``y``).

    The same rules as :func:`~ratkf_cli.estimation.update.batch_update`, in ``y``:
    ``S = H P Hᵀ + Rz`` (``Rz``: pixel noise plus the pose covariance through the
    projection Jacobian of the Cartesian point), ``G = P Hᵀ S⁻¹``, ``s = G Δ``; with
    ``rational`` the gain is scaled by ``r = min_i min(1, τ_i)`` and then shortened so
    that ``D`` (the current depth times ``ρ``) and ``ρ`` keep at least
    ``guard_depth_fraction`` of their value (``FLAG_CHEIRALITY_GUARD``);
    ``P⁺ = (1 − r) P + r P_J`` (the paper's ``P − r G H P``, ``P_J`` its Joseph form).
    A landmark is diverged when it is not in front of the current camera before the
    update (``D ≤ 0``), or ends behind the current camera (``D⁺ ≤ 0``) or the anchor
    (``ρ⁺ ≤ 0``), or the result is not finite; the stored state is then the prior.

    Args:
        y: ``(M, 3)`` ``(α, β, ρ)``; ``Py``: ``(M, 3, 3)`` their covariance.
        R0: ``(M, 3, 3)`` anchor rotations; ``c0``: ``(M, 3)`` anchor centres.
        z_px: ``(M, 2)`` undistorted observed pixels.
        K: ``(3, 3)`` intrinsics.
        pose: current camera pose (its covariance feeds ``Rz``).
        params: filter parameters.
        rational: apply the paper's correction and the guard.
        n_updates: ``(M,)`` updates applied so far (for the NIS gate).
        pixel_var_px2: ``(M,)`` pixel variance per landmark (``None``: ``σpx²``).

    Returns:
        A :class:`~ratkf_cli.estimation.update.StepResult` whose ``positions_xyz`` and
        ``covariances`` hold the stored ``y`` and its covariance (not Cartesian);
        ``depth_*`` and ``sigma_depth`` are Cartesian depths in the current camera.
    """
    Kc = check_intrinsics(K)
    R, t, cov, pivot = check_pose(pose)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _idp_update(
            np.asarray(y, dtype=np.float64),
            np.asarray(Py, dtype=np.float64),
            np.asarray(R0, dtype=np.float64),
            np.asarray(c0, dtype=np.float64),
            np.asarray(z_px, dtype=np.float64),
            Kc,
            R,
            t,
            cov,
            pivot,
            params,
            rational,
            n_updates,
            pixel_var_px2,
        )


def _idp_update(
    y: NDArray[np.float64],
    Py: NDArray[np.float64],
    R0: NDArray[np.float64],
    c0: NDArray[np.float64],
    z: NDArray[np.float64],
    Kc: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
    rational: bool,
    n_updates: NDArray[np.integer] | None,
    pixel_var_px2: NDArray[np.float64] | None,
) -> StepResult:
    M = y.shape[0]
    var_px: Any = float(params.pixel_sigma_px) ** 2 if pixel_var_px2 is None else pixel_var_px2
    KR = Kc @ R.T
    a = R[:, 2]
    # Element-wise on contiguous (M,) components (no stacked matmul: several times faster).
    R0c = np.ascontiguousarray(R0.reshape(M, 9).T)  # (9, M): R0[k, j] = R0c[3 k + j]
    kr = KR.tolist()
    # W = K Rᵀ R0: columns 0, 1 multiply α, β; column 2 is the constant o.
    W = [
        [kr[i][0] * R0c[j] + kr[i][1] * R0c[3 + j] + kr[i][2] * R0c[6 + j] for j in range(3)]
        for i in range(3)
    ]
    dc = np.ascontiguousarray((c0 - t).T)  # (3, M)
    kb = [kr[i][0] * dc[0] + kr[i][1] * dc[1] + kr[i][2] * dc[2] for i in range(3)]  # K b
    yc = np.ascontiguousarray(y.T)
    al, be, rho = yc[0], yc[1], yc[2]
    # rows of C = ∂(N1, N2, D)/∂y: (W_i0, W_i1, kb_i); offsets o_i = W_i2
    C = [(W[i][0], W[i][1], kb[i]) for i in range(3)]
    Nu, Nv, D = (C[i][0] * al + C[i][1] * be + W[i][2] + C[i][2] * rho for i in range(3))
    # optical depth in the current camera: a·(R0 m) / ρ + a·(c0 − t)
    a0, a1, a2 = a.tolist()
    aR0 = [a0 * R0c[j] + a1 * R0c[3 + j] + a2 * R0c[6 + j] for j in range(3)]  # a·R0_j
    gz_m = aR0[0] * al + aR0[1] * be + aR0[2]  # a·(R0 m)
    ac = a0 * dc[0] + a1 * dc[1] + a2 * dc[2]
    ok = (rho > 0.0) & (D > 0.0) & np.isfinite(D)
    inv_rho = 1.0 / np.where(ok, rho, 1.0)
    depth = gz_m * inv_rho + ac
    ok &= depth > params.min_depth_m
    inv_D = 1.0 / np.where(ok, D, 1.0)
    hu, hv = Nu * inv_D, Nv * inv_D
    # H = (1/D) [C1 − h_u C3; C2 − h_v C3]
    Hu = [(C[0][j] - hu * C[2][j]) * inv_D for j in range(3)]
    Hv = [(C[1][j] - hv * C[2][j]) * inv_D for j in range(3)]
    Pc = np.ascontiguousarray(Py.reshape(M, 9).T)  # (9, M)
    p = [[Pc[3 * i + j] for j in range(3)] for i in range(3)]
    pu = [p[i][0] * Hu[0] + p[i][1] * Hu[1] + p[i][2] * Hu[2] for i in range(3)]  # P Hᵀ
    pv = [p[i][0] * Hv[0] + p[i][1] * Hv[1] + p[i][2] * Hv[2] for i in range(3)]
    rz00: Any = var_px
    rz01: Any = 0.0
    rz11: Any = var_px
    if cov is not None:
        # pose noise through the Cartesian projection Jacobian H_X at X = c0 + R0 m / ρ
        m = np.column_stack((al, be, np.ones(M)))
        X = c0 + np.einsum("mij,mj->mi", R0, m) * inv_rho[:, None]
        inv_DX = rho * inv_D  # 1 / D_X, D_X = D / ρ
        HXu = (KR[0][None, :] - hu[:, None] * KR[2][None, :]) * inv_DX[:, None]
        HXv = (KR[1][None, :] - hv[:, None] * KR[2][None, :]) * inv_DX[:, None]
        e = X - pivot
        Ju = np.concatenate((-HXu, np.cross(HXu, e)), axis=1)  # (M, 6) ∂h_u/∂(δt, δθ)
        Jv = np.concatenate((-HXv, np.cross(HXv, e)), axis=1)
        Ju_c, Jv_c = Ju @ cov, Jv @ cov
        rz00 = var_px + (Ju_c * Ju).sum(axis=1)
        rz01 = (Ju_c * Jv).sum(axis=1)
        rz11 = var_px + (Jv_c * Jv).sum(axis=1)
    s00 = Hu[0] * pu[0] + Hu[1] * pu[1] + Hu[2] * pu[2] + rz00  # S = H P Hᵀ + Rz
    s01 = Hu[0] * pv[0] + Hu[1] * pv[1] + Hu[2] * pv[2] + rz01
    s11 = Hv[0] * pv[0] + Hv[1] * pv[1] + Hv[2] * pv[2] + rz11
    det = s00 * s11 - s01 * s01
    ok &= np.isfinite(det) & (det > 0.0)
    inv_det = 1.0 / np.where(ok, det, 1.0)
    i00, i11, i01 = s11 * inv_det, s00 * inv_det, -s01 * inv_det
    du = np.where(ok, z[:, 0] - hu, 0.0)  # Δ = z − h
    dv = np.where(ok, z[:, 1] - hv, 0.0)
    w0 = i00 * du + i01 * dv
    w1 = i01 * du + i11 * dv
    nis = du * w0 + dv * w1
    sx = [pu[i] * w0 + pv[i] * w1 for i in range(3)]  # s = G Δ
    dND = [C[i][0] * sx[0] + C[i][1] * sx[1] + C[i][2] * sx[2] for i in range(3)]
    if rational:
        ru = np.where(ok, rational_coefficients(z[:, 0], Nu, D, dND[0], dND[2]), 1.0)
        rv = np.where(ok, rational_coefficients(z[:, 1], Nv, D, dND[1], dND[2]), 1.0)
        r = np.minimum(ru, rv)  # r = min_i min(1, τ_i)   (paper eq. 10)
        f = params.guard_depth_fraction
        r_new = r
        for val, step in ((D, dND[2]), (rho, sx[2])):  # keep D and ρ ≥ f × their value
            hit = ok & (val + r_new * step < f * val)
            r_new = np.where(hit, (f - 1.0) * val / np.where(hit, step, -1.0), r_new)
        guarded = ok & (r_new < r)
        r = r_new
        r_dims = np.column_stack((ru, rv))
    else:
        guarded = np.zeros(M, dtype=bool)
        r = np.ones(M)
        r_dims = np.ones((M, 2))
    gated = np.zeros(M, dtype=bool)
    if params.gate_nis is not None:
        eligible = (
            np.full(M, params.gate_min_updates == 0)
            if n_updates is None
            else np.asarray(n_updates) >= params.gate_min_updates
        )
        gated = ok & eligible & ~(nis <= params.gate_nis)
    applied = ok & ~gated
    r = np.where(applied, r, 0.0)
    flags = (
        (applied & (r < 1.0)).view(np.uint8) * np.uint8(FLAG_CORRECTED)
        | (applied & guarded).view(np.uint8) * np.uint8(FLAG_CHEIRALITY_GUARD)
        | gated.view(np.uint8) * np.uint8(FLAG_GATED)
    )
    yn = [y[:, i] + r * sx[i] for i in range(3)]  # y⁺ = y + r G Δ   (paper eq. 11)
    gu = [pu[i] * i00 + pv[i] * i01 for i in range(3)]  # G columns
    gv = [pu[i] * i01 + pv[i] * i11 for i in range(3)]
    # P⁺ = (1 − r) P + r P_J, P_J the Joseph form of P − G H P (see update.batch_update)
    AP = [[p[i][j] - gu[i] * pu[j] - gv[i] * pv[j] for j in range(3)] for i in range(3)]
    alpha = [
        rz00 * gu[i] + rz01 * gv[i] - (AP[i][0] * Hu[0] + AP[i][1] * Hu[1] + AP[i][2] * Hu[2])
        for i in range(3)
    ]
    beta = [
        rz01 * gu[i] + rz11 * gv[i] - (AP[i][0] * Hv[0] + AP[i][1] * Hv[1] + AP[i][2] * Hv[2])
        for i in range(3)
    ]
    one_minus_r = 1.0 - r
    q = {
        (i, j): one_minus_r * p[i][j] + r * (AP[i][j] + alpha[i] * gu[j] + beta[i] * gv[j])
        for i in range(3)
        for j in range(i, 3)
    }
    D_new = C[2][0] * yn[0] + C[2][1] * yn[1] + C[2][2] * yn[2] + W[2][2]
    total = yn[0] + yn[1] + yn[2]
    for v in q.values():
        total = total + v
    finite = np.isfinite(total)
    store = applied & finite
    behind = store & ~((D_new > 0.0) & (yn[2] > 0.0))
    diverged = ~ok | (applied & ~finite) | behind
    y_out = np.empty((M, 3))
    Pu = np.empty((9, M))
    for i in range(3):
        y_out[:, i] = np.where(store, yn[i], yc[i])
        for j in range(i, 3):
            Pu[3 * i + j] = np.where(store, q[(i, j)], Pc[3 * i + j])
            Pu[3 * j + i] = Pu[3 * i + j]
    P_out = Pu.T.reshape(M, 3, 3)
    flags |= (behind | (~ok & ~(D > 0.0))).view(np.uint8) * np.uint8(FLAG_NEGATIVE_DEPTH)
    # Cartesian depth in the current camera after the update, and its σ (J P Jᵀ)
    rho_o = y_out[:, 2]
    pos = rho_o > 0.0
    safe = np.where(pos, rho_o, 1.0)
    gz_o = aR0[0] * y_out[:, 0] + aR0[1] * y_out[:, 1] + aR0[2]
    depth_after = np.where(pos, gz_o / safe + ac, -1.0)
    jd = (aR0[0] / safe, aR0[1] / safe, -gz_o / (safe * safe))
    var_depth = sum(jd[i] * jd[j] * Pu[3 * i + j] for i in range(3) for j in range(3))
    return StepResult(
        positions_xyz=y_out,
        covariances=P_out,
        applied=applied,
        diverged=diverged,
        innovation=np.column_stack((du, dv)),
        nis=nis,
        r_dims=r_dims,
        r=r,
        depth_before=np.where(np.isfinite(depth), depth, 0.0),
        depth_after=np.where(np.isfinite(depth_after), depth_after, -1.0),
        sigma_depth=np.sqrt(np.where(np.isfinite(var_depth), np.maximum(var_depth, 0.0), 0.0)),
        flags=flags,
    )


class IdpFilterBank(LandmarkFilterBank):
    """Anchored inverse-depth landmarks: ``idp`` (EKF in ``y``) and ``idp-rational``.

    Initialisation (undelayed, at the first sighting): ``(α, β)`` from ``K⁻¹ (u, v, 1)``,
    ``ρ₀ = 1 / init_depth_m`` with σ :attr:`FilterParams.inverse_depth_sigma`; the pixel
    and pose noise of :func:`~ratkf_cli.estimation.noise.initial_ray_noise` are carried
    into ``y`` through ``∂y/∂X``. Unlike a Cartesian ellipsoid, a Gaussian in ``ρ`` covers
    depths from near to infinity, so a too-near initial depth stays consistent.
    :meth:`table` returns Cartesian positions and covariances (:func:`idp_to_xyz`).
    """

    METHODS = ("idp", "idp-rational")

    def __init__(self, method: str, params: FilterParams) -> None:
        super().__init__(method, params)
        self._rational = method == "idp-rational"

    def _allocate(self, capacity: int) -> None:
        old = getattr(self, "_R0", None)
        n = self._n
        super()._allocate(capacity)
        R0 = np.zeros((capacity, 3, 3))
        if old is not None:
            R0[:n] = old[:n]
        self._R0: NDArray[np.float64] = R0

    def _initial_state(
        self, z: NDArray[np.float64], K: NDArray[np.float64], pose: CameraPose
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        R, t, cov, pivot = check_pose(pose)
        x0, _, C, ray_c = initial_ray_noise(z, K, R, t, cov, pivot, self.params)
        k = z.shape[0]
        _, Jy = xyz_to_idp(x0, np.broadcast_to(R, (k, 3, 3)), np.broadcast_to(t, (k, 3)))
        y0 = np.column_stack(
            (ray_c[:, 0], ray_c[:, 1], np.full(k, 1.0 / float(self.params.init_depth_m)))
        )
        P0 = Jy @ C @ Jy.transpose(0, 2, 1)  # pixel and pose noise, in y
        P0[:, 2, 2] += self.params.inverse_depth_sigma**2
        return y0, 0.5 * (P0 + P0.transpose(0, 2, 1))

    def _on_created(
        self,
        rows: NDArray[np.intp],
        z: NDArray[np.float64],
        K: NDArray[np.float64],
        pose: CameraPose,
    ) -> None:
        self._R0[rows] = np.asarray(pose.rotation_wc, dtype=np.float64)

    def _step(
        self,
        rows: NDArray[np.intp],
        z: NDArray[np.float64],
        K: NDArray[np.float64],
        pose: CameraPose,
    ) -> StepResult:
        return idp_batch_update(
            np.take(self._x, rows, axis=0),
            np.take(self._P, rows, axis=0),
            np.take(self._R0, rows, axis=0),
            np.take(self._anchor_center, rows, axis=0),
            z,
            K,
            pose,
            self.params,
            rational=self._rational,
            n_updates=np.take(self._updates, rows),
            pixel_var_px2=pixel_variance(self.params, np.take(self._sightings, rows) - 1),
        )

    def _positions_covariances(
        self, rows: NDArray[np.intp]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return idp_to_xyz(self._x[rows], self._P[rows], self._R0[rows], self._anchor_center[rows])
