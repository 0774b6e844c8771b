"""One vectorised EKF / rational-corrected update of ``M`` Cartesian landmarks.

This is the numerical core of ``ekf`` and ``rational``
(:class:`~ratkf_cli.estimation.bank.LandmarkFilterBank`): the :class:`CartesianKernel` of
:mod:`~ratkf_cli.estimation.kernel`, run by its chunk driver. Every quantity is computed
for all landmarks of a chunk at once with element-wise 2×2 / 3×3 arithmetic (no
per-landmark Python loop, no ``np.linalg`` on stacks). :func:`batch_update` is the same
update on ``(M, 3)`` / ``(M, 3, 3)`` stacks, for scripts, tests and the paper figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.ekf_steps import Gain, Work, apply_step, kalman_gain, lin3, pose_noise
from ratkf_cli.estimation.kernel import (
    Camera,
    ComponentStep,
    LandmarkBlock,
    StepResult,
    run_kernel,
)
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.rational import rational_coefficients_into
from ratkf_cli.estimation.records import FLAG_NEGATIVE_DEPTH
from ratkf_cli.estimation.scratch import Rows, scratch
from ratkf_cli.geometry.pose import CameraPose

__all__ = ["CartesianKernel", "batch_update"]

F64 = NDArray[np.float64]
#: Rows of the float work array of one chunk of :meth:`CartesianKernel.update`.
_NF = 64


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
    block = LandmarkBlock.of_stacks(
        positions_xyz,
        covariances,
        z_px,
        n_updates=n_updates,
        pixel_var_px2=pixel_var_px2,
        anchor_axis_w=anchor_axis_w,
        anchor_center_w=anchor_center_w,
    )
    kernel = CartesianKernel(rational=rational)
    return run_kernel(kernel, block, Camera.of(K, pose), params).step_result()


@dataclass(frozen=True, slots=True)
class CartesianKernel:
    """The EKF (``rational=False``) or rational-corrected update of Cartesian landmarks.

    The rules are those of :func:`batch_update`; the block's state is world ``x, y, z``.
    """

    rational: bool

    def update(
        self, block: LandmarkBlock, camera: Camera, params: FilterParams, out: ComponentStep
    ) -> None:
        """One chunk (a :class:`~ratkf_cli.estimation.kernel.Kernel`); every row is ``(m,)``."""
        m = block.m
        w = Work.of(
            Rows(scratch("cartesian", _NF, m)), Rows(scratch("cartesian-bool", 12, m, np.bool_))
        )
        new, tmp = w.new, w.tmp
        x = (block.state[0], block.state[1], block.state[2])
        P6 = block.cov  # (6, m): its rows are the upper triangle
        zu, zv = block.z[0], block.z[1]
        depth = out.depth_before
        var_px: NDArray[np.float64] | float = (
            float(params.pixel_sigma_px) ** 2 if block.pixel_var is None else block.pixel_var
        )
        p = _Projection.of(w, camera, x, depth, params)
        J = scratch("pose-j", 12, m).reshape(2, 6, m) if camera.cov is not None else None
        H = p.jacobian(w, J)
        rz = (
            None
            if J is None or camera.cov is None
            else pose_noise(new, tmp, J, x, camera.pivot, camera.cov)
        )
        Hb = H if J is None else J[:, 0:3]  # with a pose covariance: H's rows as one block
        g = kalman_gain(w, Hb, P6, rz, var_px, (zu, zv), (p.hu, p.hv), p.ok, out.nis)
        guarded = w.newb()
        if self.rational:
            self._rational(w, p, g, (zu, zv), params, guarded, out)
        else:
            guarded.fill(False)
            out.r.fill(1.0)
            out.r_dims[...] = 1.0
        new.free(p.Nu, p.Nv, p.hu, p.hv)
        if not p.d_is_depth:
            new.free(p.D)
        store, finite = apply_step(w, g, x, P6, p.ok, guarded, params, block.n_updates, out)
        _diverged_and_depth(w, p, g, block, store, finite, out)
        out.innovation[:, 0] = g.du
        out.innovation[:, 1] = g.dv

    @staticmethod
    def _rational(
        w: Work,
        p: _Projection,
        g: Gain,
        z: tuple[F64, F64],
        params: FilterParams,
        guarded: NDArray[np.bool_],
        out: ComponentStep,
    ) -> None:
        """The paper's ``r`` (eq. 10) and the cheirality guard into ``out.r``, ``guarded``."""
        new, tmp, tmp2 = w.new, w.tmp, w.tmp2
        (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = p.kr
        a0, a1, a2 = p.a
        sx0, sx1, sx2 = g.sx
        depth, r, ok, D = out.depth_before, out.r, p.ok, p.D
        ds = lin3(new(), tmp, a0, sx0, a1, sx1, a2, sx2)  # depth change along the full step
        dD = ds if p.d_is_depth else lin3(new(), tmp, k20, sx0, k21, sx1, k22, sx2)  # K3 Rᵀ s
        r_i = []
        for zi, Ni, ki in ((z[0], p.Nu, (k00, k01, k02)), (z[1], p.Nv, (k10, k11, k12))):
            dN = lin3(new(), tmp, ki[0], sx0, ki[1], sx1, ki[2], sx2)  # K_i Rᵀ s
            r_i.append(rational_coefficients_into(zi, Ni, D, dN, dD, new(), (tmp, tmp2)))
            new.free(dN)
        r_u, r_v = r_i
        if g.any_not_ok:
            np.copyto(r_u, 1.0, where=g.not_ok)
            np.copyto(r_v, 1.0, where=g.not_ok)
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
        out.r_dims[:, 0] = r_u
        out.r_dims[:, 1] = r_v
        new.free(ds, r_u, r_v, floor)
        if not p.d_is_depth:
            new.free(dD)


@dataclass(slots=True, eq=False)
class _Projection:
    """The projection of a chunk's prior points in the current camera (work rows).

    ``N_i = K_i Rᵀ (X − t)``, ``D = K3 Rᵀ (X − t)`` (the depth row itself when
    ``d_is_depth``), ``h = N / D``, ``ok``: in front by more than ``min_depth_m``.
    """

    kr: list[list[float]]
    a: list[float]
    t: list[float]
    Nu: F64
    Nv: F64
    D: F64
    hu: F64
    hv: F64
    inv_D: F64
    ok: NDArray[np.bool_]
    d_is_depth: bool

    @classmethod
    def of(
        cls,
        w: Work,
        camera: Camera,
        x: tuple[F64, F64, F64],
        depth: F64,
        params: FilterParams,
    ) -> _Projection:
        """Project ``x``; the optical depth goes into ``depth``."""
        new, tmp, bt = w.new, w.tmp, w.bt
        R, t = camera.R, camera.t
        # Scalars of K Rᵀ (rows K_i Rᵀ), the optical axis a and the centre t.
        kr = (camera.K @ R.T).tolist()
        (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = kr
        a0, a1, a2 = R[:, 2].tolist()
        t0, t1, t2 = t.tolist()
        d0 = np.subtract(x[0], t0, out=new())
        d1 = np.subtract(x[1], t1, out=new())
        d2 = np.subtract(x[2], t2, out=new())
        Nu = lin3(new(), tmp, k00, d0, k01, d1, k02, d2)  # N_i = K_i Rᵀ (X − t)
        Nv = lin3(new(), tmp, k10, d0, k11, d1, k12, d2)
        lin3(depth, tmp, a0, d0, a1, d1, a2, d2)  # optical z in the current camera
        # D = K3 Rᵀ (X − t); K3 = (0, 0, 1) (every pinhole K) makes K3 Rᵀ the optical axis
        # exactly, and D the depth to the last bit
        d_is_depth = (k20, k21, k22) == (a0, a1, a2)
        D = depth if d_is_depth else lin3(new(), tmp, k20, d0, k21, d1, k22, d2)
        new.free(d0, d1, d2)
        # A point at (or behind) the image plane has no usable projection: not updated.
        ok = np.greater(depth, params.min_depth_m, out=w.newb())
        ok &= np.greater(D, 0.0, out=bt)
        inv_D = new()
        inv_D.fill(1.0)
        np.divide(1.0, D, out=inv_D, where=ok)
        hu = np.multiply(Nu, inv_D, out=new())  # h = (N1/D, N2/D)
        hv = np.multiply(Nv, inv_D, out=new())
        return cls(kr, [a0, a1, a2], [t0, t1, t2], Nu, Nv, D, hu, hv, inv_D, ok, d_is_depth)

    def jacobian(self, w: Work, J: F64 | None) -> list[F64]:
        """``H = (1/D) [K1 − h_u K3; K2 − h_v K3] Rᵀ``: rows ``Hu0 Hu1 Hu2 Hv0 Hv1 Hv2``.

        With a pose covariance ``H`` is written straight into the pose-noise Jacobian ``J``
        ``(2, 6, m)``: ``J[0]`` for ``u``, ``J[1]`` for ``v``, rows 0-2 = ``H``.
        """
        (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = self.kr
        hu, hv = self.hu, self.hv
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
            row = w.new() if J is None else J[k // 3, k % 3]
            np.multiply(h, k2, out=row)
            np.subtract(kk, row, out=row)
            row *= self.inv_D
            H.append(row)
        w.new.free(self.inv_D)
        return H


def _diverged_and_depth(
    w: Work,
    p: _Projection,
    g: Gain,
    block: LandmarkBlock,
    store: NDArray[np.bool_],
    finite: NDArray[np.bool_],
    out: ComponentStep,
) -> None:
    """``out.diverged``, ``FLAG_NEGATIVE_DEPTH``, ``out.depth_after`` and ``out.sigma_depth``."""
    new, newb, tmp, tmp2, bt = w.new, w.newb, w.tmp, w.tmp2, w.bt
    a0, a1, a2 = p.a
    t0, t1, t2 = p.t
    xo = [out.state_xyz[k] for k in range(3)]
    Po = [out.state_cov[k] for k in range(6)]
    depth, applied, diverged, flags = out.depth_before, out.applied, out.diverged, out.flags
    not_ok = g.not_ok
    depth_after = out.depth_after
    e0 = np.subtract(xo[0], t0, out=new())
    e1 = np.subtract(xo[1], t1, out=new())
    e2 = np.subtract(xo[2], t2, out=new())
    lin3(depth_after, tmp, a0, e0, a1, e1, a2, e2)
    behind = np.greater(depth_after, 0.0, out=newb())
    np.logical_not(behind, out=behind)
    behind &= store
    # diverged = ~ok | (applied & ~finite) | behind
    np.logical_not(finite, out=bt)
    bt &= applied
    np.logical_or(not_ok, bt, out=diverged)
    diverged |= behind
    axis, offset, center = block.anchor_axis, block.anchor_offset, block.anchor_center
    if axis is not None and (center is not None or offset is not None):
        aa = (axis[0], axis[1], axis[2])
        if offset is not None:  # a·X − a·c
            adepth = lin3(new(), tmp, aa[0], xo[0], aa[1], xo[1], aa[2], xo[2])
            adepth -= offset
        else:
            assert center is not None
            for k in range(3):
                np.subtract(xo[k], center[k], out=(e0, e1, e2)[k])
            adepth = lin3(new(), tmp, aa[0], e0, aa[1], e1, aa[2], e2)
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
    var_depth = lin3(new(), tmp, a0 * a0, Po[0], a1 * a1, Po[3], a2 * a2, Po[5])
    cross = lin3(tmp2, tmp, a0 * a1, Po[1], a0 * a2, Po[2], a1 * a2, Po[4])
    cross *= 2.0
    var_depth += cross
    np.maximum(var_depth, 0.0, out=var_depth)
    np.sqrt(var_depth, out=out.sigma_depth)
