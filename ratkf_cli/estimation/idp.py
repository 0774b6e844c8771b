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
from ratkf_cli.estimation.noise import pixel_variance, shared_ray_noise
from ratkf_cli.estimation.observation import check_intrinsics, check_pose
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.rational import rational_coefficients_into
from ratkf_cli.estimation.records import (
    FLAG_NEGATIVE_DEPTH,
)
from ratkf_cli.estimation.scratch import Rows, chunks, scratch
from ratkf_cli.estimation.shared import content_key, shared
from ratkf_cli.estimation.update import (
    _FULL,
    _UPPER,
    ComponentStep,
    StepResult,
    _lin2,
    _lin3,
    apply_step,
    kalman_gain,
    pose_noise,
    upper_rows,
)
from ratkf_cli.geometry.pose import CameraPose

__all__ = [
    "IdpFilterBank",
    "idp_batch_update",
    "idp_initial_state",
    "idp_to_xyz",
    "idp_to_xyz_components",
    "xyz_to_idp",
]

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
        P: ``(M, 3, 3)`` covariance of ``y`` (symmetric: its upper triangle is used).
        R0: ``(M, 3, 3)`` anchor rotations (camera → world).
        c0: ``(M, 3)`` anchor centres, metres.

    Returns:
        ``X = c0 + R0 m / ρ`` ``(M, 3)`` and ``J P Jᵀ`` ``(M, 3, 3)`` with
        ``J = [R0₀/ρ, R0₁/ρ, −R0 m/ρ²]``; ``ρ`` is clamped to at least
        :data:`MIN_OUTPUT_RHO` so both are finite. Wraps :func:`idp_to_xyz_components`.
    """
    y_a = np.asarray(y, dtype=np.float64)
    M = y_a.shape[0]
    return idp_to_xyz_components(
        np.ascontiguousarray(y_a.T),
        np.ascontiguousarray(np.asarray(P, dtype=np.float64).reshape(M, 9)[:, _UPPER].T),
        np.ascontiguousarray(np.asarray(R0, dtype=np.float64).reshape(M, 9).T),
        np.ascontiguousarray(np.asarray(c0, dtype=np.float64).T),
    )


def idp_to_xyz_components(
    yc: NDArray[np.float64],
    Pc: NDArray[np.float64],
    R0c: NDArray[np.float64],
    c0c: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`idp_to_xyz` on component rows (the storage layout of the bank).

    Args:
        yc: ``(3, M)`` rows ``α, β, ρ``.
        Pc: ``(6, M)`` upper triangle of their covariance (``P00 P01 P02 P11 P12 P22``).
        R0c: ``(9, M)`` anchor rotations, row ``3 k + j`` = ``R0[k, j]``.
        c0c: ``(3, M)`` anchor centres, metres.

    Returns:
        New C-contiguous arrays: ``X`` ``(M, 3)`` metres and ``J P Jᵀ`` ``(M, 3, 3)`` m².
    """
    M = yc.shape[1]
    X = np.empty((M, 3))
    Px_out = np.empty((M, 3, 3))
    for s in chunks(M):
        m = s.stop - s.start
        w = scratch("idp-xyz", 53, m)
        rho = np.maximum(yc[2, s], MIN_OUTPUT_RHO, out=w[0])
        R0 = R0c[:, s].reshape(3, 3, m)  # R0[k, j]
        ray = np.multiply(R0[:, 0], yc[0, s], out=w[1:4])  # R0 m, m = (α, β, 1)
        ray += np.multiply(R0[:, 1], yc[1, s], out=w[4:7])
        ray += R0[:, 2]
        Xv = X[s].T
        np.divide(ray, rho, out=Xv)
        Xv += c0c[:, s]
        J = w[7:16].reshape(3, 3, m)  # J[k, j] = ∂X_k/∂y_j
        np.divide(R0[:, 0:2], rho, out=J[:, 0:2])
        rho2 = np.multiply(rho, rho, out=w[16])
        np.divide(ray, rho2, out=J[:, 2])
        np.negative(J[:, 2], out=J[:, 2])
        Pf = Pc[:, s].take(_FULL, axis=0, out=w[17:26]).reshape(3, 3, m)
        JP = w[26:35].reshape(3, 3, m)  # (J P)[k, l] = Σ_j J[k, j] P[j, l]
        t = w[35:44].reshape(3, 3, m)
        np.multiply(J[:, 0:1], Pf[0], out=JP)
        for j in (1, 2):
            JP += np.multiply(J[:, j : j + 1], Pf[j], out=t)
        Px = w[44:53].reshape(3, 3, m)  # (J P Jᵀ)[k, l] = Σ_j (J P)[k, j] J[l, j]
        np.multiply(JP[:, None, 0], J[None, :, 0], out=Px)
        for j in (1, 2):
            Px += np.multiply(JP[:, None, j], J[None, :, j], out=t)
        ov = Px_out[s].transpose(1, 2, 0)
        np.add(Px, Px.transpose(1, 0, 2), out=ov)  # symmetrised
        ov *= 0.5
    return X, Px_out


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
    y_a = np.asarray(y, dtype=np.float64)
    M = y_a.shape[0]
    step = idp_batch_update_components(
        np.ascontiguousarray(y_a.T),
        upper_rows(np.asarray(Py, dtype=np.float64).reshape(M, 3, 3)),
        np.ascontiguousarray(np.asarray(R0, dtype=np.float64).reshape(M, 9).T),
        np.ascontiguousarray(np.asarray(c0, dtype=np.float64).T),
        np.ascontiguousarray(np.asarray(z_px, dtype=np.float64).T),
        K,
        pose,
        params,
        rational=rational,
        n_updates=n_updates,
        pixel_var_px2=pixel_var_px2,
    )
    return step.step_result()


def idp_batch_update_components(
    yc: NDArray[np.float64],
    Pc: NDArray[np.float64],
    R0c: NDArray[np.float64],
    c0c: NDArray[np.float64],
    zc: NDArray[np.float64],
    K: NDArray[np.float64],
    pose: CameraPose,
    params: FilterParams,
    *,
    rational: bool,
    n_updates: NDArray[np.integer] | None = None,
    pixel_var_px2: NDArray[np.float64] | None = None,
    y_out: NDArray[np.float64] | None = None,
    P_out: NDArray[np.float64] | None = None,
) -> ComponentStep:
    """:func:`idp_batch_update` on component rows (the storage layout of the bank).

    Args:
        yc: ``(3, M)`` rows ``α, β, ρ``; ``Pc``: ``(6, M)`` upper triangle of their
            covariance (``P00 P01 P02 P11 P12 P22``).
        R0c: ``(9, M)`` anchor rotations, row ``3 k + j`` = ``R0[k, j]``.
        c0c: ``(3, M)`` anchor centres.
        zc: ``(2, M)`` undistorted observed pixels.
        K, pose, params, rational, n_updates, pixel_var_px2: as :func:`idp_batch_update`.
        y_out: ``(3, M)`` array receiving the stored ``y`` (new when ``None``).
        P_out: ``(6, M)`` array receiving the stored covariance (new when ``None``).

    Returns:
        A :class:`~ratkf_cli.estimation.update.ComponentStep` (state in ``y``).
    """
    M = yc.shape[1]
    Kc = check_intrinsics(K)
    R, t, cov, pivot = check_pose(pose)
    out = ComponentStep(
        state_xyz=np.empty((3, M)) if y_out is None else y_out,
        state_cov=np.empty((6, M)) if P_out is None else P_out,
        applied=np.empty(M, dtype=bool),
        diverged=np.empty(M, dtype=bool),
        innovation=np.empty((M, 2)),
        nis=np.empty(M),
        r_dims=np.empty((M, 2)),
        r=np.empty(M),
        depth_before=np.empty(M),
        depth_after=np.empty(M),
        sigma_depth=np.empty(M),
        flags=np.empty(M, dtype=np.uint8),
    )
    var_px = None if pixel_var_px2 is None else np.asarray(pixel_var_px2, dtype=np.float64)
    upd = None if n_updates is None else np.asarray(n_updates)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for s in chunks(M):
            _idp_chunk(
                s, yc, Pc, R0c, c0c, zc, Kc, R, t, cov, pivot, params, rational, upd, var_px, out
            )
    return out


def _idp_chunk(
    s: slice,
    yc: NDArray[np.float64],
    Pc: NDArray[np.float64],
    R0c: NDArray[np.float64],
    c0c: NDArray[np.float64],
    zc: NDArray[np.float64],
    Kc: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
    rational: bool,
    n_updates_all: NDArray[np.integer] | None,
    var_all: NDArray[np.float64] | None,
    res: ComponentStep,
) -> None:
    """One chunk of :func:`idp_batch_update_components` (element-wise on ``(m,)`` rows)."""
    m = s.stop - s.start
    new = Rows(scratch("idp", 96, m))
    newb = Rows(scratch("idp-bool", 14, m, np.bool_))
    tmp, tmp2 = new(), new()
    bt = newb()
    y = (yc[0, s], yc[1, s], yc[2, s])
    al, be, rho = y
    P6 = tuple(Pc[k, s] for k in range(6))
    R0 = [R0c[k, s] for k in range(9)]  # R0[k, j] = R0[3 k + j]
    zu, zv = zc[0, s], zc[1, s]
    yo = [res.state_xyz[k, s] for k in range(3)]
    Po = [res.state_cov[k, s] for k in range(6)]
    nis, r, depth = res.nis[s], res.r[s], res.depth_before[s]
    applied, diverged, flags = res.applied[s], res.diverged[s], res.flags[s]
    var_px: Any = float(params.pixel_sigma_px) ** 2 if var_all is None else var_all[s]
    KR = Kc @ R.T
    kr = KR.tolist()
    a0, a1, a2 = R[:, 2].tolist()
    # W = K Rᵀ R0: columns 0, 1 multiply α, β; column 2 is the constant o. Products by
    # K Rᵀ as element-wise products summed over k in order (_lin3: the rounding of a
    # matrix product summed left to right), three rows per call (row i of W: the rows
    # R0[k, :] scaled by KR[i, k]).
    wk = scratch("idp-w", 21, m)
    R3 = R0c[:, s].reshape(3, 3, m)  # R3[k, j] = R0[k, j]
    t3 = wk[15:18]  # a three-row temporary
    Wb = wk[0:9].reshape(3, 3, m)
    for i in range(3):
        Wi = np.multiply(kr[i][0], R3[0], out=Wb[i])
        Wi += np.multiply(kr[i][1], R3[1], out=t3)
        Wi += np.multiply(kr[i][2], R3[2], out=t3)
    W = [[Wb[i, j] for j in range(3)] for i in range(3)]
    dcb = np.subtract(c0c[:, s], t[:, None], out=wk[9:12])  # c0 − t
    dc = [dcb[0], dcb[1], dcb[2]]
    kbb = np.multiply(KR[:, 0:1], dc[0], out=wk[12:15])  # K b = K Rᵀ (c0 − t)
    kbb += np.multiply(KR[:, 1:2], dc[1], out=t3)
    kbb += np.multiply(KR[:, 2:3], dc[2], out=t3)
    kb = [kbb[0], kbb[1], kbb[2]]
    # rows of C = ∂(N1, N2, D)/∂y: (W_i0, W_i1, kb_i); offsets o_i = W_i2
    C = [(W[i][0], W[i][1], kb[i]) for i in range(3)]
    # Optical depth in the current camera: a·(R0 m) / ρ + a·(c0 − t). With K3 = (0, 0, 1)
    # (every pinhole K) the row K3 Rᵀ is the optical axis a to the last bit, so a·R0 is
    # W[2], a·(c0 − t) is kb[2] and a·(R0 m) is the first part of D.
    axis_row = kr[2] == [a0, a1, a2]
    ND = []
    for i in range(2 if axis_row else 3):
        n_i = _lin2(new(), tmp, C[i][0], al, C[i][1], be)
        n_i += W[i][2]
        n_i += np.multiply(C[i][2], rho, out=tmp)
        ND.append(n_i)
    if axis_row:
        aR0, ac = W[2], kb[2]
        gz_m = _lin2(new(), tmp, aR0[0], al, aR0[1], be)  # a·(R0 m)
        gz_m += aR0[2]
        D = np.multiply(C[2][2], rho, out=new())
        D += gz_m
        Nu, Nv = ND
    else:
        Nu, Nv, D = ND
        aR0 = [_lin3(new(), tmp, a0, R0[j], a1, R0[3 + j], a2, R0[6 + j]) for j in range(3)]
        ac = _lin3(new(), tmp, a0, dc[0], a1, dc[1], a2, dc[2])
        gz_m = _lin2(new(), tmp, aR0[0], al, aR0[1], be)  # a·(R0 m)
        gz_m += aR0[2]
    ok = np.greater(rho, 0.0, out=newb())
    ok &= np.greater(D, 0.0, out=bt)
    ok &= np.isfinite(D, out=bt)
    inv_rho = new()
    inv_rho.fill(1.0)
    np.divide(1.0, rho, out=inv_rho, where=ok)
    np.multiply(gz_m, inv_rho, out=depth)
    depth += ac
    new.free(gz_m)
    ok &= np.greater(depth, params.min_depth_m, out=bt)
    inv_D = new()
    inv_D.fill(1.0)
    np.divide(1.0, D, out=inv_D, where=ok)
    hu = np.multiply(Nu, inv_D, out=new())
    hv = np.multiply(Nv, inv_D, out=new())
    # H = (1/D) [C1 − h_u C3; C2 − h_v C3]
    H = []
    for h, Ci in ((hu, C[0]), (hv, C[1])):
        for j in range(3):
            row = np.multiply(h, C[2][j], out=new())
            np.subtract(Ci[j], row, out=row)
            row *= inv_D
            H.append(row)
    rz = None
    if cov is not None:
        # pose noise through the Cartesian projection Jacobian H_X at X = c0 + R0 m / ρ
        X = np.multiply(R3[:, 0], al, out=wk[18:21])  # three rows: X_k for k = 0, 1, 2
        X += np.multiply(R3[:, 1], be, out=t3)
        X += R3[:, 2]
        X *= inv_rho
        X += c0c[:, s]
        inv_DX = np.multiply(rho, inv_D, out=new())  # 1 / D_X, D_X = D / ρ
        J = scratch("pose-j", 12, m).reshape(2, 6, m)
        for i, h in ((0, hu), (1, hv)):
            Hi = np.multiply(h, KR[2][:, None], out=J[i, 0:3])  # rows j = 0, 1, 2
            np.subtract(KR[i][:, None], Hi, out=Hi)
            Hi *= inv_DX
        new.free(inv_DX)
        rz = pose_noise(new, tmp, J, (X[0], X[1], X[2]), pivot, cov)
    # (rows given back as soon as they are dead: fewer rows touched, more stay in cache)
    new.free(inv_rho, inv_D)
    g = kalman_gain(new, tmp, bt, newb(), H, P6, rz, var_px, zu, zv, hu, hv, ok, nis)
    new.free(*H, hu, hv)
    sx = g.sx
    guarded = newb()
    ru, rv = res.r_dims[s, 0], res.r_dims[s, 1]
    if rational:
        dND = [_lin3(new(), tmp, C[i][0], sx[0], C[i][1], sx[1], C[i][2], sx[2]) for i in range(3)]
        r_u = rational_coefficients_into(zu, Nu, D, dND[0], dND[2], new(), (tmp, tmp2))
        r_v = rational_coefficients_into(zv, Nv, D, dND[1], dND[2], new(), (tmp, tmp2))
        if g.any_not_ok:
            np.copyto(r_u, 1.0, where=g.not_ok)
            np.copyto(r_v, 1.0, where=g.not_ok)
        r0 = np.minimum(r_u, r_v, out=new())  # r = min_i min(1, τ_i)   (paper eq. 10)
        r[...] = r0
        f = params.guard_depth_fraction
        for val, step in ((D, dND[2]), (rho, sx[2])):  # keep D and ρ ≥ f × their value
            np.multiply(r, step, out=tmp)
            tmp += val
            np.multiply(val, f, out=tmp2)
            np.less(tmp, tmp2, out=bt)  # hit = ok & (val + r step < f val)
            bt &= ok
            np.multiply(val, f - 1.0, out=tmp)
            np.divide(tmp, step, out=r, where=bt)  # r = (f − 1) val / step
        np.less(r, r0, out=guarded)
        guarded &= ok
        ru[...] = r_u
        rv[...] = r_v
        new.free(*dND, r_u, r_v, r0)
    else:
        guarded.fill(False)
        r.fill(1.0)
        res.r_dims[s] = 1.0
    new.free(Nu, Nv)
    n_upd = None if n_updates_all is None else n_updates_all[s]
    store, finite = apply_step(
        new,
        newb,
        tmp,
        tmp2,
        bt,
        g,
        y,
        P6,
        ok,
        guarded,
        nis,
        r,
        params,
        n_upd,
        applied,
        flags,
        yo,
        Po,
    )
    new.free(*g.pu, *g.pv, g.s00, g.s01, g.s11, g.i00, g.i01, g.i11, *g.sx)
    # behind the current camera (D⁺ ≤ 0) or the anchor (ρ⁺ ≤ 0) after the update
    gz_o = _lin2(new(), tmp, aR0[0], yo[0], aR0[1], yo[1])  # a·(R0 m⁺), less a·(R0 col 2)
    if axis_row:  # the first two terms of D⁺ are those of gz_o
        D_new = np.multiply(C[2][2], yo[2], out=new())
        D_new += gz_o
    else:
        D_new = _lin3(new(), tmp, C[2][0], yo[0], C[2][1], yo[1], C[2][2], yo[2])
    D_new += W[2][2]
    gz_o += aR0[2]
    behind = np.greater(D_new, 0.0, out=newb())
    behind &= np.greater(yo[2], 0.0, out=bt)
    np.logical_not(behind, out=behind)
    behind &= store
    np.logical_not(finite, out=bt)
    bt &= applied
    np.logical_or(g.not_ok, bt, out=diverged)
    diverged |= behind
    np.greater(D, 0.0, out=bt)
    np.logical_not(bt, out=bt)
    bt &= g.not_ok
    bt |= behind
    u8 = bt.view(np.uint8)
    flags |= np.multiply(u8, np.uint8(FLAG_NEGATIVE_DEPTH), out=u8)
    # Cartesian depth in the current camera after the update, and its σ (J P Jᵀ)
    rho_o = yo[2]
    pos = np.greater(rho_o, 0.0, out=newb())
    safe = new()
    safe.fill(1.0)  # 1 / ρ⁺ where ρ⁺ > 0, else 1 (= 1 / 1)
    inv_safe = np.divide(1.0, rho_o, out=safe, where=pos)
    depth_after = res.depth_after[s]
    np.multiply(gz_o, inv_safe, out=depth_after)
    depth_after += ac
    np.logical_not(pos, out=pos)
    np.copyto(depth_after, -1.0, where=pos)
    jd0 = np.multiply(aR0[0], inv_safe, out=new())
    jd1 = np.multiply(aR0[1], inv_safe, out=new())
    jd2 = np.multiply(gz_o, inv_safe, out=new())
    jd2 *= inv_safe
    np.negative(jd2, out=jd2)
    # aᵀ-like quadratic form jdᵀ P⁺ jd (upper triangle, off-diagonal terms twice)
    var = new()
    np.multiply(jd0, jd0, out=var)
    var *= Po[0]
    for ja, jb, Pk, twice in (
        (jd1, jd1, Po[3], False),
        (jd2, jd2, Po[5], False),
        (jd0, jd1, Po[1], True),
        (jd0, jd2, Po[2], True),
        (jd1, jd2, Po[4], True),
    ):
        np.multiply(ja, jb, out=tmp)
        tmp *= Pk
        if twice:
            tmp *= 2.0
        var += tmp
    np.isfinite(var, out=bt)
    np.maximum(var, 0.0, out=var)
    np.logical_not(bt, out=bt)
    np.copyto(var, 0.0, where=bt)
    np.sqrt(var, out=res.sigma_depth[s])
    np.isfinite(depth_after, out=bt)
    np.logical_not(bt, out=bt)
    np.copyto(depth_after, -1.0, where=bt)
    np.isfinite(depth, out=bt)
    np.logical_not(bt, out=bt)
    np.copyto(depth, 0.0, where=bt)
    res.innovation[s, 0] = g.du
    res.innovation[s, 1] = g.dv


def idp_initial_state(
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    pose_cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Undelayed inverse-depth state of new landmarks anchored at the current camera.

    ``(α, β)`` from ``K⁻¹ (u, v, 1)``, ``ρ₀ = 1 / init_depth_m``; the pixel and pose noise
    of :func:`~ratkf_cli.estimation.noise.initial_ray_noise` carried into ``y`` through
    ``∂y/∂X``, plus :attr:`FilterParams.inverse_depth_sigma`² on ``ρ``.

    Args:
        z_px: ``(k, 2)`` undistorted pixels; ``K`` ``(3, 3)`` intrinsics.
        R: ``(3, 3)`` camera → world rotation; ``t``: ``(3,)`` camera centre, metres.
        pose_cov: ``(6, 6)`` pose covariance or ``None``; ``pivot``: ``(3,)`` its pivot.
        params: ``init_depth_m``, ``pixel_sigma_px``, ``inverse_depth_sigma``.

    Returns:
        ``y0`` ``(k, 3)`` and its covariance ``(k, 3, 3)`` (symmetric).
    """
    x0, _, C, ray_c = shared_ray_noise(z_px, K, R, t, pose_cov, pivot, params)
    k = z_px.shape[0]
    _, Jy = xyz_to_idp(x0, np.broadcast_to(R, (k, 3, 3)), np.broadcast_to(t, (k, 3)))
    y0 = np.column_stack((ray_c[:, 0], ray_c[:, 1], np.full(k, 1.0 / float(params.init_depth_m))))
    P0 = Jy @ C @ Jy.transpose(0, 2, 1)  # pixel and pose noise, in y
    P0[:, 2, 2] += params.inverse_depth_sigma**2
    return y0, 0.5 * (P0 + P0.transpose(0, 2, 1))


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
    #: The base rows, then the anchor rotation: row ``16 + 3 k + j`` = ``R0[k, j]``.
    _STATE_ROWS = 25

    def __init__(self, method: str, params: FilterParams) -> None:
        super().__init__(method, params)
        self._rational = method == "idp-rational"

    def _allocate(self, capacity: int) -> None:
        super()._allocate(capacity)
        R0c = self._state[16:25]  # component rows, like the state (see the base class)
        self._R0c: NDArray[np.float64] = R0c
        self._R0: NDArray[np.float64] = R0c.reshape(3, 3, capacity).transpose(2, 0, 1)

    def _initial_state(
        self, z: NDArray[np.float64], K: NDArray[np.float64], pose: CameraPose
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:func:`idp_initial_state`, shared with the other banks given the same image
        and parameters (:func:`~ratkf_cli.estimation.shared.shared`; read-only arrays)."""
        R, t, cov, pivot = self._pose_arrays(pose)
        p = self.params
        kind = (
            "idp-state",
            float(p.init_depth_m),
            float(p.pixel_sigma_px),
            float(p.inverse_depth_sigma),
        )
        return shared(
            kind,
            content_key(z, K, R, t, cov, pivot),
            lambda: idp_initial_state(z, K, R, t, cov, pivot, p),
        )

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
            self._x.take(rows, axis=0),
            self._get_P(rows),
            self._R0.take(rows, axis=0),
            self._anchor_center.take(rows, axis=0),
            z,
            K,
            pose,
            self.params,
            rational=self._rational,
            n_updates=self._updates.take(rows),
            pixel_var_px2=pixel_variance(self.params, self._sightings.take(rows) - 1),
        )

    def _step_store(
        self,
        rows: NDArray[np.intp],
        z: NDArray[np.float64],
        K: NDArray[np.float64],
        pose: CameraPose,
        sightings: NDArray[np.uint32] | None = None,
        n_updates: NDArray[np.uint32] | None = None,
    ) -> StepResult | ComponentStep:
        """:meth:`_step` and the store on component rows (1-D takes and puts)."""
        M = rows.shape[0]
        g = scratch("bank-gather", 24, M)
        # y and P (state rows 0-8), anchor centre and rotation (rows 13-24)
        self._state[0:9].take(rows, axis=1, out=g[0:9], mode="clip")
        self._state[13:25].take(rows, axis=1, out=g[9:21], mode="clip")
        g[21:23] = z.T
        var_px, n_updates = self._gather_noise(rows, g[23], sightings, n_updates)
        out = scratch("bank-store", 9, M)
        res = idp_batch_update_components(
            g[0:3],
            g[3:9],
            g[12:21],
            g[9:12],
            g[21:23],
            K,
            pose,
            self.params,
            rational=self._rational,
            n_updates=n_updates,
            pixel_var_px2=var_px,
            y_out=out[0:3],
            P_out=out[3:9],
        )
        self._scatter_components(rows, out)
        return res

    def _positions_covariances(
        self, rows: NDArray[np.intp]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        g = self._state.take(rows, axis=1)  # y, P, anchor centre and rotation rows
        return idp_to_xyz_components(g[0:3], g[3:9], g[16:25], g[13:16])
