"""One vectorised EKF / rational-corrected update of ``M`` Cartesian landmarks.

This is the numerical core of :class:`~ratkf_cli.estimation.bank.LandmarkFilterBank`, kept
as a pure function of arrays so tests can call it row by row and in a batch. Every
quantity is computed for all ``M`` landmarks at once with element-wise 2×2 / 3×3
arithmetic (no per-landmark Python loop, no ``np.linalg`` on stacks).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.observation import check_intrinsics, check_pose
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.rational import rational_coefficients_into
from ratkf_cli.estimation.records import (
    FLAG_CHEIRALITY_GUARD,
    FLAG_CORRECTED,
    FLAG_GATED,
    FLAG_NEGATIVE_DEPTH,
)
from ratkf_cli.estimation.scratch import Rows, chunks, scratch
from ratkf_cli.geometry.pose import CameraPose

__all__ = [
    "ComponentStep",
    "StepResult",
    "batch_update",
    "batch_update_components",
    "component_rows",
    "upper_rows",
]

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
    gain by ``r = min_i min(1, τ_i)``
    (:func:`~ratkf_cli.estimation.rational.rational_coefficients`) and then applies the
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
    step = batch_update_components(
        np.ascontiguousarray(x.T),
        upper_rows(P),
        np.ascontiguousarray(z.T),
        K,
        pose,
        params,
        rational=rational,
        n_updates=n_updates,
        anchor_center_c=component_rows(anchor_center_w),
        anchor_axis_c=component_rows(anchor_axis_w),
        pixel_var_px2=pixel_var_px2,
    )
    return step.step_result()


#: Rows of the float work array of one chunk of :func:`_update_chunk`.
_NF = 64


@dataclass(frozen=True, slots=True, eq=False)
class ComponentStep:
    """Result of :func:`batch_update_components` for ``M`` landmarks.

    The same quantities as :class:`StepResult`, with the state to store as component
    rows: ``state_xyz`` ``(3, M)`` (``x, y, z``) and ``state_cov`` ``(6, M)`` (the upper
    triangle ``P00 P01 P02 P11 P12 P22``); these two are the ``x_out`` / ``P_out`` arrays
    given to :func:`batch_update_components` (or new ones).
    """

    state_xyz: NDArray[np.float64]
    state_cov: NDArray[np.float64]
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

    def step_result(self) -> StepResult:
        """The same step with the state as ``(M, 3)`` means and ``(M, 3, 3)`` covariances."""
        m = self.state_xyz.shape[1]
        return StepResult(
            positions_xyz=np.ascontiguousarray(self.state_xyz.T),
            covariances=np.ascontiguousarray(self.state_cov[_FULL].T).reshape(m, 3, 3),
            applied=self.applied,
            diverged=self.diverged,
            innovation=self.innovation,
            nis=self.nis,
            r_dims=self.r_dims,
            r=self.r,
            depth_before=self.depth_before,
            depth_after=self.depth_after,
            sigma_depth=self.sigma_depth,
            flags=self.flags,
        )


def component_rows(a: NDArray[np.floating] | None) -> NDArray[np.float64] | None:
    """``(M, k)`` per-landmark vectors as contiguous ``(k, M)`` float rows (``None`` stays)."""
    if a is None:
        return None
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64).T)


def upper_rows(P: NDArray[np.floating]) -> NDArray[np.float64]:
    """``(M, 3, 3)`` symmetric matrices as the ``(6, M)`` rows of their upper triangles."""
    m = P.shape[0]
    return np.ascontiguousarray(np.asarray(P, dtype=np.float64).reshape(m, 9)[:, _UPPER].T)


def batch_update_components(
    xc: NDArray[np.float64],
    Pc: NDArray[np.float64],
    zc: NDArray[np.float64],
    K: NDArray[np.float64],
    pose: CameraPose,
    params: FilterParams,
    *,
    rational: bool,
    n_updates: NDArray[np.integer] | None = None,
    anchor_center_c: NDArray[np.float64] | None = None,
    anchor_axis_c: NDArray[np.float64] | None = None,
    pixel_var_px2: NDArray[np.float64] | None = None,
    x_out: NDArray[np.float64] | None = None,
    P_out: NDArray[np.float64] | None = None,
    anchor_offset: NDArray[np.float64] | None = None,
) -> ComponentStep:
    """:func:`batch_update` on component rows (the storage layout of the filter bank).

    Args:
        xc: ``(3, M)`` prior means, one row per coordinate.
        Pc: ``(6, M)`` prior covariances, upper triangle ``P00 P01 P02 P11 P12 P22``.
        zc: ``(2, M)`` undistorted observed pixels ``u``, ``v``.
        K, pose, params, rational, n_updates, pixel_var_px2: as :func:`batch_update`.
        anchor_center_c: ``(3, M)`` anchor camera centres (rows), see :func:`batch_update`.
        anchor_axis_c: ``(3, M)`` anchor optical axes (rows).
        anchor_offset: ``(M,)`` ``a·c`` of each anchor (axis ``a``, centre ``c``), metres;
            with ``anchor_axis_c`` it replaces ``anchor_center_c`` (the anchor depth is
            then ``a·X − a·c`` instead of ``a·(X − c)``).
        x_out: ``(3, M)`` array that receives the state to store (new when ``None``); may
            not overlap the inputs.
        P_out: ``(6, M)`` array that receives the covariance to store (same rules).

    Returns:
        A :class:`ComponentStep`.
    """
    M = xc.shape[1]
    if xc.shape != (3, M) or Pc.shape != (6, M) or zc.shape != (2, M):
        raise ValueError(
            f"expected (3, M), (6, M), (2, M) arrays, got {xc.shape!r}, {Pc.shape!r}, {zc.shape!r}"
        )
    Kc = check_intrinsics(K)
    R, t, cov, pivot = check_pose(pose)
    x_out = np.empty((3, M)) if x_out is None else x_out
    P_out = np.empty((6, M)) if P_out is None else P_out
    out = ComponentStep(
        state_xyz=x_out,
        state_cov=P_out,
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
    # Non-finite intermediate values (overflow for absurd covariances) are detected and
    # handled below (the landmark is flagged, its last finite state kept): no warnings.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for s in chunks(M):
            _update_chunk(
                s,
                xc,
                Pc,
                zc,
                Kc,
                R,
                t,
                cov,
                pivot,
                params,
                rational,
                upd,
                anchor_center_c,
                anchor_axis_c,
                anchor_offset,
                var_px,
                out,
            )
    return out


def _lin3(
    out: NDArray[np.float64],
    tmp: NDArray[np.float64],
    c0: Any,
    a0: NDArray[np.float64],
    c1: Any,
    a1: NDArray[np.float64],
    c2: Any,
    a2: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``out = c0 a0 + c1 a1 + c2 a2`` (element-wise, ``c`` scalars or rows), no allocation."""
    np.multiply(c0, a0, out=out)
    np.multiply(c1, a1, out=tmp)
    out += tmp
    np.multiply(c2, a2, out=tmp)
    out += tmp
    return out


def _lin2(
    out: NDArray[np.float64],
    tmp: NDArray[np.float64],
    c0: Any,
    a0: NDArray[np.float64],
    c1: Any,
    a1: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``out = c0 a0 + c1 a1`` (element-wise), no allocation."""
    np.multiply(c0, a0, out=out)
    np.multiply(c1, a1, out=tmp)
    out += tmp
    return out


@dataclass(slots=True, eq=False)
class _Gain:
    """Work rows of one chunk shared by the Kalman steps (see :func:`kalman_gain`)."""

    pu: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
    pv: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
    s00: NDArray[np.float64]
    s01: NDArray[np.float64]
    s11: NDArray[np.float64]
    i00: NDArray[np.float64]
    i01: NDArray[np.float64]
    i11: NDArray[np.float64]
    du: NDArray[np.float64]
    dv: NDArray[np.float64]
    sx: tuple[NDArray[np.float64], ...]
    not_ok: NDArray[np.bool_]
    any_not_ok: bool


def pose_noise(
    new: Rows,
    tmp: NDArray[np.float64],
    J: NDArray[np.float64],
    X: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    pivot: NDArray[np.float64],
    cov: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(H B) Σ (H B)ᵀ``: the pose covariance carried to the pixels (three new rows).

    ``J`` is a ``(2, 6, m)`` work array whose rows ``J[i, 0:3]`` hold the Cartesian
    projection Jacobian ``H_i = ∂h_i/∂X`` on entry; rows ``3:6`` are overwritten. ``J[i]``
    becomes ``(H B)ᵀ`` of coordinate ``i`` up to the sign of the whole matrix (irrelevant
    in ``J Σ Jᵀ``): ``∂h/∂δt = −H``, ``∂h/∂δθ = H skew(X − pivot)`` (rows
    ``H_i × (X − pivot)``, see ``pose_jacobian``), stored as ``H`` and
    ``−(H_i × e) = H_a e_b − H_b e_a``.
    """
    m = J.shape[2]
    e0 = np.subtract(X[0], pivot[0], out=new())
    e1 = np.subtract(X[1], pivot[1], out=new())
    e2 = np.subtract(X[2], pivot[2], out=new())
    for Ji in J:
        h0, h1, h2 = Ji[0], Ji[1], Ji[2]
        for row, (ha, eb, hb, ea) in zip(
            Ji[3:], ((h2, e1, h1, e2), (h0, e2, h2, e0), (h1, e0, h0, e1)), strict=True
        ):
            np.multiply(ha, eb, out=row)
            np.multiply(hb, ea, out=tmp)
            row -= tmp
    new.free(e0, e1, e2)
    SJ = np.matmul(cov, J, out=scratch("pose-sj", 12, m).reshape(2, 6, m))  # Σ Jᵀ
    rz = []
    for Ja, SJb in ((J[0], SJ[0]), (J[0], SJ[1]), (J[1], SJ[1])):
        # (J Σ Jᵀ)_ab = Σ_k J_a,k (Σ J_b)_k  (einsum: no (6, m) temporary)
        rz.append(np.einsum("km,km->m", Ja, SJb, out=new()))
    return rz[0], rz[1], rz[2]


def kalman_gain(
    new: Rows,
    tmp: NDArray[np.float64],
    bt: NDArray[np.bool_],
    not_ok: NDArray[np.bool_],
    H: list[NDArray[np.float64]],
    P6: tuple[NDArray[np.float64], ...],
    rz: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None,
    var_px: NDArray[np.float64] | float,
    zu: NDArray[np.float64],
    zv: NDArray[np.float64],
    hu: NDArray[np.float64],
    hv: NDArray[np.float64],
    ok: NDArray[np.bool_],
    nis: NDArray[np.float64],
) -> _Gain:
    """``P Hᵀ``, ``S``, ``S⁻¹``, ``Δ``, the NIS and the full step ``s = G Δ`` of one chunk.

    ``H`` holds the six rows ``Hu0 Hu1 Hu2 Hv0 Hv1 Hv2``, ``P6`` the upper triangle of
    ``P``. ``ok`` is and-ed in place with ``S`` finite and positive definite; ``not_ok``
    receives its negation; ``nis`` receives ``Δᵀ S⁻¹ Δ`` (0 where not ``ok``).
    """
    Hu0, Hu1, Hu2, Hv0, Hv1, Hv2 = H
    p00, p01, p02, p11, p12, p22 = P6
    # P Hᵀ: columns pu (for u) and pv (for v)
    pu = (
        _lin3(new(), tmp, p00, Hu0, p01, Hu1, p02, Hu2),
        _lin3(new(), tmp, p01, Hu0, p11, Hu1, p12, Hu2),
        _lin3(new(), tmp, p02, Hu0, p12, Hu1, p22, Hu2),
    )
    pv = (
        _lin3(new(), tmp, p00, Hv0, p01, Hv1, p02, Hv2),
        _lin3(new(), tmp, p01, Hv0, p11, Hv1, p12, Hv2),
        _lin3(new(), tmp, p02, Hv0, p12, Hv1, p22, Hv2),
    )
    # S = H P Hᵀ + Rz   (paper eq. 1),  Rz = σ² I + (H B) Σ (H B)ᵀ
    s00 = _lin3(new(), tmp, Hu0, pu[0], Hu1, pu[1], Hu2, pu[2])
    s01 = _lin3(new(), tmp, Hu0, pv[0], Hu1, pv[1], Hu2, pv[2])
    s11 = _lin3(new(), tmp, Hv0, pv[0], Hv1, pv[1], Hv2, pv[2])
    if rz is None:
        s00 += var_px
        s11 += var_px
    else:
        np.add(rz[0], var_px, out=rz[0])
        np.add(rz[2], var_px, out=rz[2])
        s00 += rz[0]
        s01 += rz[1]
        s11 += rz[2]
        new.free(*rz)
    det = np.multiply(s00, s11, out=new())
    det -= np.multiply(s01, s01, out=tmp)
    ok &= np.isfinite(det, out=bt)
    ok &= np.greater(det, 0.0, out=bt)
    np.logical_not(ok, out=not_ok)
    inv_det = new()
    inv_det.fill(1.0)
    np.divide(1.0, det, out=inv_det, where=ok)
    i00 = np.multiply(s11, inv_det, out=new())  # S⁻¹ (closed form, symmetric)
    i11 = np.multiply(s00, inv_det, out=new())
    i01 = np.multiply(s01, inv_det, out=new())
    np.negative(i01, out=i01)
    new.free(det, inv_det)
    du = np.subtract(zu, hu, out=new())  # Δ = z − h (0 where not defined)
    dv = np.subtract(zv, hv, out=new())
    any_not_ok = bool(not_ok.any())
    if any_not_ok:
        np.copyto(du, 0.0, where=not_ok)
        np.copyto(dv, 0.0, where=not_ok)
    w0 = _lin2(new(), tmp, i00, du, i01, dv)  # S⁻¹ Δ
    w1 = _lin2(new(), tmp, i01, du, i11, dv)
    _lin2(nis, tmp, du, w0, dv, w1)  # NIS = Δᵀ S⁻¹ Δ
    sx = tuple(_lin2(new(), tmp, pu[i], w0, pv[i], w1) for i in range(3))  # s = G Δ
    new.free(w0, w1)
    return _Gain(
        pu=pu,
        pv=pv,
        s00=s00,
        s01=s01,
        s11=s11,
        i00=i00,
        i01=i01,
        i11=i11,
        du=du,
        dv=dv,
        sx=sx,
        not_ok=not_ok,
        any_not_ok=any_not_ok,
    )


def apply_step(
    new: Rows,
    newb: Rows,
    tmp: NDArray[np.float64],
    tmp2: NDArray[np.float64],
    bt: NDArray[np.bool_],
    g: _Gain,
    y: tuple[NDArray[np.float64], ...],
    P6: tuple[NDArray[np.float64], ...],
    ok: NDArray[np.bool_],
    guarded: NDArray[np.bool_],
    nis: NDArray[np.float64],
    r: NDArray[np.float64],
    params: FilterParams,
    n_updates: NDArray[np.integer] | None,
    applied: NDArray[np.bool_],
    flags: NDArray[np.uint8],
    yo: list[NDArray[np.float64]],
    Po: list[NDArray[np.float64]],
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Gate, then ``y⁺ = y + r s`` and ``P⁺ = P − r G H P`` (Joseph form) into ``yo``, ``Po``.

    Sets ``applied`` (``ok`` and not gated), zeroes ``r`` where not applied, writes the
    ``FLAG_CORRECTED | FLAG_CHEIRALITY_GUARD | FLAG_GATED`` bits into ``flags``, and keeps
    the prior state where the update is not applied or not finite.

    Returns:
        ``(store, finite)``: the new state was stored; the updated state was finite.
    """
    gated = newb()
    gated.fill(False)
    if params.gate_nis is not None:
        np.less_equal(nis, params.gate_nis, out=gated)
        np.logical_not(gated, out=gated)  # ~(nis ≤ gate): NaN is gated
        gated &= ok
        if n_updates is None:
            if params.gate_min_updates != 0:
                gated.fill(False)
        else:
            gated &= np.greater_equal(n_updates, params.gate_min_updates, out=bt)
    np.logical_not(gated, out=applied)
    applied &= ok
    np.logical_not(applied, out=bt)
    if bt.any():
        np.copyto(r, 0.0, where=bt)
    # (bit arithmetic on bool arrays: boolean-mask assignment is ~10× slower)
    u8 = bt.view(np.uint8)
    np.less(r, 1.0, out=bt)
    bt &= applied
    np.multiply(u8, np.uint8(FLAG_CORRECTED), out=flags)
    np.logical_and(applied, guarded, out=bt)
    flags |= np.multiply(u8, np.uint8(FLAG_CHEIRALITY_GUARD), out=u8)
    flags |= np.multiply(gated.view(np.uint8), np.uint8(FLAG_GATED), out=u8)

    # Ω = r G,  y⁺ = y + Ω Δ = y + r s                       (paper eq. 11)
    for yk, sk, out in zip(y, g.sx, yo, strict=True):
        np.multiply(r, sk, out=out)
        out += yk
    # G = P Hᵀ S⁻¹: rows g_i = (gu_i, gv_i); P Hᵀ: rows p_i = (pu_i, pv_i)
    pu, pv = g.pu, g.pv
    gu = [_lin2(new(), tmp, pu[i], g.i00, pv[i], g.i01) for i in range(3)]
    gv = [_lin2(new(), tmp, pu[i], g.i01, pv[i], g.i11) for i in range(3)]
    # e_i = g_i S − p_i: zero for the exact optimal gain, the rounding of G otherwise
    eu = [_lin2(new(), tmp, gu[i], g.s00, gv[i], g.s01) for i in range(3)]
    ev = [_lin2(new(), tmp, gu[i], g.s01, gv[i], g.s11) for i in range(3)]
    for i in range(3):
        eu[i] -= pu[i]
        ev[i] -= pv[i]
    # P⁺ = P − Ω H P = P − r G H P                                    (paper eq. 11)
    # is evaluated as (1 − r) P + r P_J, P_J the Joseph form of P − G H P:
    #   P_J = (I − G H) P (I − G H)ᵀ + G Rz Gᵀ = P − G Uᵀ − U Gᵀ + G S Gᵀ   (U = P Hᵀ)
    #       = P − g_i·p_j + e_i·g_j      (entry i, j; since G S = U + E)
    # For the optimal G both are the same matrix (E = 0 exactly), but P_J is first-order
    # insensitive to rounding in G = P Hᵀ S⁻¹, whose relative error grows with cond(S);
    # the plain P − G H P loses positive semi-definiteness when ‖H P Hᵀ‖ ≫ Rz (measured:
    # 1e-3 px noise). Upper triangle only, mirrored by the reader: symmetric by construction.
    for k, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        q = Po[k]
        _lin2(q, tmp, gu[i], pu[j], gv[i], pv[j])  # g_i·p_j
        q -= _lin2(tmp2, tmp, eu[i], gu[j], ev[i], gv[j])  # − e_i·g_j
        q *= r
        np.subtract(P6[k], q, out=q)  # P − r (P − P_J)
    new.free(*gu, *gv, *eu, *ev)

    total = np.add(yo[0], yo[1], out=tmp)
    for arr in (yo[2], *Po):
        total += arr
    finite = np.isfinite(total, out=newb())
    store = np.logical_and(applied, finite, out=newb())
    np.logical_not(store, out=bt)
    if bt.any():
        for new_k, old_k in zip((*yo, *Po), (*y, *P6), strict=True):
            np.copyto(new_k, old_k, where=bt)
    return store, finite


def _update_chunk(
    s: slice,
    xc_all: NDArray[np.float64],
    Pc_all: NDArray[np.float64],
    zc_all: NDArray[np.float64],
    Kc: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
    rational: bool,
    n_updates_all: NDArray[np.integer] | None,
    anchor_c_all: NDArray[np.float64] | None,
    anchor_a_all: NDArray[np.float64] | None,
    anchor_o_all: NDArray[np.float64] | None,
    var_all: NDArray[np.float64] | None,
    res: ComponentStep,
) -> None:
    """One chunk of :func:`batch_update_components`; every row is a contiguous ``(m,)``."""
    m = s.stop - s.start
    new = Rows(scratch("cartesian", _NF, m))
    newb = Rows(scratch("cartesian-bool", 12, m, np.bool_))
    x = (xc_all[0, s], xc_all[1, s], xc_all[2, s])
    P6 = tuple(Pc_all[k, s] for k in range(6))
    zu, zv = zc_all[0, s], zc_all[1, s]
    xo = [res.state_xyz[k, s] for k in range(3)]
    Po = [res.state_cov[k, s] for k in range(6)]
    depth, nis, r = res.depth_before[s], res.nis[s], res.r[s]
    applied, diverged, flags = res.applied[s], res.diverged[s], res.flags[s]
    var_px: NDArray[np.float64] | float = (
        float(params.pixel_sigma_px) ** 2 if var_all is None else var_all[s]
    )
    # Scalars of K Rᵀ (rows K_i Rᵀ), the optical axis a and the centre t.
    (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = (Kc @ R.T).tolist()
    a0, a1, a2 = R[:, 2].tolist()
    t0, t1, t2 = t.tolist()
    tmp, tmp2 = new(), new()
    bt = newb()

    d0 = np.subtract(x[0], t0, out=new())
    d1 = np.subtract(x[1], t1, out=new())
    d2 = np.subtract(x[2], t2, out=new())
    Nu = _lin3(new(), tmp, k00, d0, k01, d1, k02, d2)  # N_i = K_i Rᵀ (X − t)
    Nv = _lin3(new(), tmp, k10, d0, k11, d1, k12, d2)
    _lin3(depth, tmp, a0, d0, a1, d1, a2, d2)  # optical z in the current camera
    # D = K3 Rᵀ (X − t); K3 = (0, 0, 1) (every pinhole K) makes K3 Rᵀ the optical axis
    # exactly, and D the depth to the last bit
    d_is_depth = (k20, k21, k22) == (a0, a1, a2)
    D = depth if d_is_depth else _lin3(new(), tmp, k20, d0, k21, d1, k22, d2)
    new.free(d0, d1, d2)
    # A point at (or behind) the image plane has no usable projection: not updated.
    ok = np.greater(depth, params.min_depth_m, out=newb())
    ok &= np.greater(D, 0.0, out=bt)
    inv_D = new()
    inv_D.fill(1.0)
    np.divide(1.0, D, out=inv_D, where=ok)
    hu = np.multiply(Nu, inv_D, out=new())  # h = (N1/D, N2/D)
    hv = np.multiply(Nv, inv_D, out=new())
    # H = (1/D) [K1 − h_u K3; K2 − h_v K3] Rᵀ. With a pose covariance H is written straight
    # into the pose-noise Jacobian J (2, 6, m): J[0] for u, J[1] for v, rows 0-2 = H.
    J = scratch("pose-j", 12, m).reshape(2, 6, m) if cov is not None else None
    H = []
    for k, (h, kk, k2) in enumerate(
        (
            (hu, k00, k20),
            (hu, k01, k21),
            (hu, k02, k22),
            (hv, k10, k20),
            (hv, k11, k21),
            (hv, k12, k22),
        )
    ):
        row = new() if J is None else J[k // 3, k % 3]
        np.multiply(h, k2, out=row)
        np.subtract(kk, row, out=row)
        row *= inv_D
        H.append(row)
    new.free(inv_D)
    rz = None if J is None or cov is None else pose_noise(new, tmp, J, x, pivot, cov)
    g = kalman_gain(new, tmp, bt, newb(), H, P6, rz, var_px, zu, zv, hu, hv, ok, nis)
    not_ok = g.not_ok
    sx0, sx1, sx2 = g.sx

    guarded = newb()
    ru, rv = res.r_dims[s, 0], res.r_dims[s, 1]  # strided views, written once each
    if rational:
        ds = _lin3(new(), tmp, a0, sx0, a1, sx1, a2, sx2)  # depth change along the full step
        dD = ds if d_is_depth else _lin3(new(), tmp, k20, sx0, k21, sx1, k22, sx2)  # K3 Rᵀ s
        r_i = []
        for zi, Ni, ki in ((zu, Nu, (k00, k01, k02)), (zv, Nv, (k10, k11, k12))):
            dN = _lin3(new(), tmp, ki[0], sx0, ki[1], sx1, ki[2], sx2)  # K_i Rᵀ s
            r_i.append(rational_coefficients_into(zi, Ni, D, dN, dD, new(), (tmp, tmp2)))
            new.free(dN)
        r_u, r_v = r_i
        if g.any_not_ok:
            np.copyto(r_u, 1.0, where=not_ok)
            np.copyto(r_v, 1.0, where=not_ok)
        np.minimum(r_u, r_v, out=r)  # r = min_i min(1, τ_i)      (paper eq. 10, Algorithm 1)
        # Cheirality guard: keep depth(X + r s) ≥ floor, with 0 < floor < depth_before.
        floor = np.multiply(depth, params.guard_depth_fraction, out=new())
        np.maximum(floor, params.min_depth_m, out=floor)
        np.multiply(r, ds, out=tmp)
        tmp += depth
        np.less(tmp, floor, out=guarded)
        guarded &= ok
        floor -= depth
        np.divide(floor, ds, out=r, where=guarded)  # r = (floor − depth) / ds
        ru[...] = r_u
        rv[...] = r_v
        new.free(ds, r_u, r_v, floor)
        if not d_is_depth:
            new.free(dD)
    else:
        guarded.fill(False)
        r.fill(1.0)
        res.r_dims[s] = 1.0
    new.free(Nu, Nv, hu, hv)
    if not d_is_depth:
        new.free(D)

    n_upd = None if n_updates_all is None else n_updates_all[s]
    store, finite = apply_step(
        new,
        newb,
        tmp,
        tmp2,
        bt,
        g,
        x,
        P6,
        ok,
        guarded,
        nis,
        r,
        params,
        n_upd,
        applied,
        flags,
        xo,
        Po,
    )

    depth_after = res.depth_after[s]
    e0 = np.subtract(xo[0], t0, out=new())
    e1 = np.subtract(xo[1], t1, out=new())
    e2 = np.subtract(xo[2], t2, out=new())
    _lin3(depth_after, tmp, a0, e0, a1, e1, a2, e2)
    behind = np.greater(depth_after, 0.0, out=newb())
    np.logical_not(behind, out=behind)
    behind &= store
    # diverged = ~ok | (applied & ~finite) | behind
    np.logical_not(finite, out=bt)
    bt &= applied
    np.logical_or(not_ok, bt, out=diverged)
    diverged |= behind
    if anchor_a_all is not None and (anchor_c_all is not None or anchor_o_all is not None):
        aa = (anchor_a_all[0, s], anchor_a_all[1, s], anchor_a_all[2, s])
        if anchor_o_all is not None:  # a·X − a·c
            adepth = _lin3(new(), tmp, aa[0], xo[0], aa[1], xo[1], aa[2], xo[2])
            adepth -= anchor_o_all[s]
        else:
            assert anchor_c_all is not None
            for k in range(3):
                np.subtract(xo[k], anchor_c_all[k, s], out=(e0, e1, e2)[k])
            adepth = _lin3(new(), tmp, aa[0], e0, aa[1], e1, aa[2], e2)
        np.greater(adepth, 0.0, out=bt)
        np.logical_not(bt, out=bt)
        bt &= store
        diverged |= bt
    # FLAG_NEGATIVE_DEPTH: behind | (~ok & ~(depth > 0))
    np.greater(depth, 0.0, out=bt)
    np.logical_not(bt, out=bt)
    bt &= not_ok
    bt |= behind
    u8 = bt.view(np.uint8)
    flags |= np.multiply(u8, np.uint8(FLAG_NEGATIVE_DEPTH), out=u8)

    # aᵀ P⁺ a
    var_depth = _lin3(new(), tmp, a0 * a0, Po[0], a1 * a1, Po[3], a2 * a2, Po[5])
    cross = _lin3(tmp2, tmp, a0 * a1, Po[1], a0 * a2, Po[2], a1 * a2, Po[4])
    cross *= 2.0
    var_depth += cross
    np.maximum(var_depth, 0.0, out=var_depth)
    np.sqrt(var_depth, out=res.sigma_depth[s])
    res.innovation[s, 0] = g.du
    res.innovation[s, 1] = g.dv
