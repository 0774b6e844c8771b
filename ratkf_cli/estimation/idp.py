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

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.bank import LandmarkFilterBank
from ratkf_cli.estimation.ekf_steps import Work, apply_step, kalman_gain, lin2, lin3, pose_noise
from ratkf_cli.estimation.idp_coords import idp_initial_state, idp_to_xyz_components
from ratkf_cli.estimation.kernel import Camera, ComponentStep, Kernel, LandmarkBlock
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.rational import rational_coefficients_into
from ratkf_cli.estimation.records import FLAG_NEGATIVE_DEPTH
from ratkf_cli.estimation.scratch import Rows, scratch
from ratkf_cli.estimation.shared import content_key, shared
from ratkf_cli.geometry.pose import CameraPose

__all__ = ["IdpFilterBank", "IdpKernel"]


@dataclass(frozen=True, slots=True)
class IdpKernel:
    """The update of inverse-depth landmarks, EKF (``rational=False``) or rational, in ``y``.

    The same rules as :class:`~ratkf_cli.estimation.update.CartesianKernel`, in ``y``:
    ``S = H P Hᵀ + Rz`` (``Rz``: pixel noise plus the pose covariance through the
    projection Jacobian of the Cartesian point), ``G = P Hᵀ S⁻¹``, ``s = G Δ``; with
    ``rational`` the gain is scaled by ``r = min_i min(1, τ_i)`` and then shortened so
    that ``D`` (the current depth times ``ρ``) and ``ρ`` keep at least
    ``guard_depth_fraction`` of their value (``FLAG_CHEIRALITY_GUARD``);
    ``P⁺ = (1 − r) P + r P_J`` (the paper's ``P − r G H P``, ``P_J`` its Joseph form).
    A landmark is diverged when it is not in front of the current camera before the
    update (``D ≤ 0``), or ends behind the current camera (``D⁺ ≤ 0``) or the anchor
    (``ρ⁺ ≤ 0``), or the result is not finite; the stored state is then the prior.

    The block's state is ``y`` ``(α, β, ρ)`` with its covariance, ``anchor_rotation`` and
    ``anchor_center`` the anchor ``R0`` and ``c0``. The result's state is ``y``;
    ``depth_*`` and ``sigma_depth`` are Cartesian depths in the current camera.
    """

    rational: bool

    def update(
        self, block: LandmarkBlock, camera: Camera, params: FilterParams, out: ComponentStep
    ) -> None:
        """One chunk (a :class:`~ratkf_cli.estimation.kernel.Kernel`), on ``(m,)`` rows.

        Kept as one function (about 180 lines) on purpose: one pass of stages (the affine
        map ``C y + o``, prediction and Jacobian, gain, rational coefficient and guard,
        store, diagnostics in Cartesian depth) over rows of one scratch array that are
        handed on and given back as soon as they are dead; split, each stage would take
        and return a dozen rows and the allocation order, which the bit-identical results
        and the cache behaviour depend on, would be spread over several functions. The
        last, self-contained stage (the Cartesian depth after the update) is
        :func:`_depth_after`.
        """
        # Long: one inverse-depth chunk as in-place steps whose rounding the bit-identical tests pin
        rational = self.rational
        m = block.m
        w = Work.of(Rows(scratch("idp", 96, m)), Rows(scratch("idp-bool", 14, m, np.bool_)))
        new, newb, tmp, tmp2, bt = w.new, w.newb, w.tmp, w.tmp2, w.bt
        R0c, c0c = block.anchor_rotation, block.anchor_center
        assert R0c is not None and c0c is not None, "the inverse-depth block has anchors"
        y = (block.state[0], block.state[1], block.state[2])
        al, be, rho = y
        P6 = block.cov  # (6, m): its rows are the upper triangle
        R0 = [R0c[k] for k in range(9)]  # R0[k, j] = R0[3 k + j]
        zu, zv = block.z[0], block.z[1]
        yo = [out.state_xyz[k] for k in range(3)]
        nis, r, depth = out.nis, out.r, out.depth_before
        applied, diverged, flags = out.applied, out.diverged, out.flags
        var_px: Any = (
            float(params.pixel_sigma_px) ** 2 if block.pixel_var is None else block.pixel_var
        )
        R, t, cov, pivot = camera.R, camera.t, camera.cov, camera.pivot
        KR = camera.K @ R.T
        kr = KR.tolist()
        a0, a1, a2 = R[:, 2].tolist()
        # W = K Rᵀ R0: columns 0, 1 multiply α, β; column 2 is the constant o. Products by
        # K Rᵀ as element-wise products summed over k in order (lin3: the rounding of a
        # matrix product summed left to right), three rows per call (row i of W: the rows
        # R0[k, :] scaled by KR[i, k]).
        wk = scratch("idp-w", 21, m)
        R3 = R0c.reshape(3, 3, m)  # R3[k, j] = R0[k, j]
        t3 = wk[15:18]  # a three-row temporary
        Wb = wk[0:9].reshape(3, 3, m)
        for i in range(3):
            Wi = np.multiply(kr[i][0], R3[0], out=Wb[i])
            Wi += np.multiply(kr[i][1], R3[1], out=t3)
            Wi += np.multiply(kr[i][2], R3[2], out=t3)
        W = [[Wb[i, j] for j in range(3)] for i in range(3)]
        dcb = np.subtract(c0c, t[:, None], out=wk[9:12])  # c0 − t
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
            n_i = lin2(new(), tmp, C[i][0], al, C[i][1], be)
            n_i += W[i][2]
            n_i += np.multiply(C[i][2], rho, out=tmp)
            ND.append(n_i)
        if axis_row:
            aR0, ac = W[2], kb[2]
            gz_m = lin2(new(), tmp, aR0[0], al, aR0[1], be)  # a·(R0 m)
            gz_m += aR0[2]
            D = np.multiply(C[2][2], rho, out=new())
            D += gz_m
            Nu, Nv = ND
        else:
            Nu, Nv, D = ND
            aR0 = [lin3(new(), tmp, a0, R0[j], a1, R0[3 + j], a2, R0[6 + j]) for j in range(3)]
            ac = lin3(new(), tmp, a0, dc[0], a1, dc[1], a2, dc[2])
            gz_m = lin2(new(), tmp, aR0[0], al, aR0[1], be)  # a·(R0 m)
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
            X += c0c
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
        g = kalman_gain(w, H, P6, rz, var_px, (zu, zv), (hu, hv), ok, nis)
        new.free(*H, hu, hv)
        sx = g.sx
        guarded = newb()
        ru, rv = out.r_dims[:, 0], out.r_dims[:, 1]
        if rational:
            dND = [
                lin3(new(), tmp, C[i][0], sx[0], C[i][1], sx[1], C[i][2], sx[2]) for i in range(3)
            ]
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
            out.r_dims[...] = 1.0
        new.free(Nu, Nv)
        store, finite = apply_step(w, g, y, P6, ok, guarded, params, block.n_updates, out)
        new.free(g.i00, g.i01, g.i11)  # (pu, pv, S and sx: the gain's own scratch)
        # behind the current camera (D⁺ ≤ 0) or the anchor (ρ⁺ ≤ 0) after the update
        gz_o = lin2(new(), tmp, aR0[0], yo[0], aR0[1], yo[1])  # a·(R0 m⁺), less a·(R0 col 2)
        if axis_row:  # the first two terms of D⁺ are those of gz_o
            D_new = np.multiply(C[2][2], yo[2], out=new())
            D_new += gz_o
        else:
            D_new = lin3(new(), tmp, C[2][0], yo[0], C[2][1], yo[1], C[2][2], yo[2])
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
        _depth_after(w, gz_o, aR0, ac, out)
        out.innovation[:, 0] = g.du
        out.innovation[:, 1] = g.dv


def _depth_after(
    w: Work,
    gz_o: NDArray[np.float64],
    aR0: list[NDArray[np.float64]],
    ac: NDArray[np.float64],
    out: ComponentStep,
) -> None:
    """``out.depth_after`` (−1 where not in front of the anchor) and ``out.sigma_depth``
    (``sqrt(jdᵀ P⁺ jd)``, ``jd`` the gradient of the depth in ``y``) of the stored ``y``;
    ``out.depth_before`` 0 where not finite. ``gz_o`` = ``a·(R0 m⁺)``, ``aR0`` the rows
    ``a·R0``, ``ac`` = ``a·(c0 − t)`` (``a`` the current optical axis)."""
    new, newb, tmp, bt = w.new, w.newb, w.tmp, w.bt
    yo = [out.state_xyz[k] for k in range(3)]
    Po = [out.state_cov[k] for k in range(6)]
    depth = out.depth_before
    rho_o = yo[2]
    pos = np.greater(rho_o, 0.0, out=newb())
    safe = new()
    safe.fill(1.0)  # 1 / ρ⁺ where ρ⁺ > 0, else 1 (= 1 / 1)
    inv_safe = np.divide(1.0, rho_o, out=safe, where=pos)
    depth_after = out.depth_after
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
    np.sqrt(var, out=out.sigma_depth)
    np.isfinite(depth_after, out=bt)
    np.logical_not(bt, out=bt)
    np.copyto(depth_after, -1.0, where=bt)
    np.isfinite(depth, out=bt)
    np.logical_not(bt, out=bt)
    np.copyto(depth, 0.0, where=bt)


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
    _KERNELS: ClassVar[dict[str, Kernel]] = {
        "idp": IdpKernel(rational=False),
        "idp-rational": IdpKernel(rational=True),
    }
    #: The base rows, then the anchor rotation: row ``16 + 3 k + j`` = ``R0[k, j]``.
    _STATE_ROWS = 25
    _ROTATION_ROWS = slice(16, 25)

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

    def _positions_covariances(
        self, rows: NDArray[np.intp]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        g = self._state.take(rows, axis=1)  # y, P, anchor centre and rotation rows
        return idp_to_xyz_components(g[0:3], g[3:9], g[16:25], g[13:16])
