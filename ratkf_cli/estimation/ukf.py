"""Batched unscented Kalman filter of Cartesian landmarks (``ukf``), for comparison.

The scaled sigma points of van der Merwe (the ``MerweScaledSigmaPoints`` of filterpy, with
the same ``α, β, κ``): ``λ = α² (n + κ) − n``, ``X₀ = x``, ``X_{1+j} = x + L_j``,
``X_{1+n+j} = x − L_j`` with ``L`` the lower Cholesky factor of ``(n + λ) P`` (``L_j`` its
columns), weights ``Wm₀ = λ/(n+λ)``, ``Wc₀ = Wm₀ + 1 − α² + β``, ``W_i = 1/(2(n+λ))``.
The update is the standard one (filterpy ``UnscentedKalmanFilter.update`` after a
``predict`` with the identity motion model and no process noise)::

    ȳ = Σ Wm_i h(X_i),  Pyy = Σ Wc_i (Y_i − ȳ)(Y_i − ȳ)ᵀ + Rz,  Pxy = Σ Wc_i (X_i − x)(Y_i − ȳ)ᵀ
    K = Pxy Pyy⁻¹,  x⁺ = x + K (z − ȳ),  P⁺ = P − K Pyy Kᵀ

**Sigma points behind the camera.** A pinhole projection has no value at or behind the
image plane, and an undelayed landmark's ellipsoid is long along the ray, so its sigma
points can cross the camera. For such a landmark the spread is shrunk by the largest
``c ∈ (0, 1]`` that keeps every sigma point at least ``max(min_depth_m,
guard_depth_fraction · depth)`` in front of the current camera (depth is linear in the
point, so ``c`` is exact), and the projected deviations are scaled back by ``1/c``
(``Y_i' = Y₀ + (Y_i − Y₀)/c``, only where ``c < 1``): the unscented transform over the
reachable region, a central-difference estimate of the spread the full points would have
had. Such updates are flagged ``FLAG_CHEIRALITY_GUARD``. No sigma point of an updated
landmark is behind the camera; a landmark not in front of it is not updated (its
intermediate values are discarded), so no NaN reaches the result.

``Rz`` is the pixel noise plus the pose covariance through the projection Jacobian at the
mean (as for the other methods).

**Layout.** The kernel (:class:`UkfKernel`) works on the component rows of a
:class:`~ratkf_cli.estimation.kernel.LandmarkBlock`, like the other methods: the sigma
points' ``(N1, N2, D)`` are a ``(3, 7, m)`` block, computed as ``K Rᵀ (x − t) ± c K Rᵀ L_j``
(the projection is linear before the division), their pixels ``(2, 7, m)``, ``L``
``(3, 3, m)``, ``Pxy`` and the gain ``(3, 2, m)``. Products by constant matrices are
element-wise products summed in order over a leading axis, not ``matmul``/``einsum``,
whose rounding can depend on the batch size, so a landmark's result does not depend on
the other landmarks of the batch (the one exception is the ``Σ Jᵀ`` matmul of the pose
noise, as in the other methods).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.bank import LandmarkFilterBank
from ratkf_cli.estimation.ekf_steps import gate
from ratkf_cli.estimation.kernel import UPPER, Camera, ComponentStep, Kernel, LandmarkBlock
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.records import FLAG_CHEIRALITY_GUARD, FLAG_GATED, FLAG_NEGATIVE_DEPTH
from ratkf_cli.estimation.scratch import scratch

__all__ = ["UkfFilterBank", "UkfKernel", "merwe_weights"]


def merwe_weights(
    n: int, alpha: float, beta: float, kappa: float
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """``(n + λ, Wm (2n+1,), Wc (2n+1,))`` of the scaled sigma points."""
    lam = alpha**2 * (n + kappa) - n
    c = n + lam
    Wm = np.full(2 * n + 1, 0.5 / c)
    Wc = Wm.copy()
    Wm[0] = lam / c
    Wc[0] = lam / c + 1.0 - alpha**2 + beta
    return c, Wm, Wc


@functools.lru_cache(maxsize=8)
def _merwe_weights_3(
    alpha: float, beta: float, kappa: float
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """:func:`merwe_weights` of a 3-D state, computed once per parameters (read-only)."""
    c, Wm, Wc = merwe_weights(3, alpha, beta, kappa)
    Wm.setflags(write=False)
    Wc.setflags(write=False)
    return c, Wm, Wc


class _Blocks:
    """Consecutive ``(*shape, m)`` blocks of the rows of one scratch array."""

    __slots__ = ("_buf", "_i", "_m")

    def __init__(self, buf: NDArray[Any]) -> None:
        self._buf = buf
        self._i = 0
        self._m = buf.shape[1]

    def __call__(self, *shape: int) -> NDArray[Any]:
        n = 1
        for k in shape:
            n *= k
        block = self._buf[self._i : self._i + n]
        self._i += n
        return block.reshape(*shape, self._m) if shape else block[0]


#: Rows of the float / bool work arrays of one chunk of :func:`UkfKernel.update`.
_NF = 156
_NB = 20


@dataclass(frozen=True, slots=True)
class UkfKernel:
    """The unscented update of Cartesian landmarks (see the module).

    Same rules and result as :class:`~ratkf_cli.estimation.update.CartesianKernel`
    (``r`` is 1 for an applied update, 0 otherwise); the block's ``obs_cov``, when given,
    replaces ``Rz`` (the pixel and pose noise) entirely, as filterpy's ``R`` does.
    """

    def update(
        self, block: LandmarkBlock, camera: Camera, params: FilterParams, out: ComponentStep
    ) -> None:
        """One chunk (a :class:`~ratkf_cli.estimation.kernel.Kernel`).

        Kept as one function (about 200 lines) on purpose: it is one pass of stages
        (sigma points, guard, unscented moments, gain, store, diagnostics) over ~40 work
        blocks of one scratch array, each handed to the next stage; split, every stage
        would take and return a dozen of them, and the order of the blocks (which the
        bit-identical results and the cache behaviour depend on) would be spread out. The
        one self-contained stage, the Cholesky factor, is :func:`_cholesky3`.

        Every quantity is a block of ``(m,)`` rows: the sigma points ``(3, 7, m)``, their
        pixels ``(2, 7, m)``, ``L`` ``(3, 3, m)``, ``Pxy`` and ``G`` ``(3, 2, m)``; the linear
        maps by ``K Rᵀ`` are one matmul each.
        """
        # Long: one UKF chunk as in-place steps whose rounding the bit-identical tests pin
        m = block.m
        blk = _Blocks(scratch("ukf", _NF, m))
        bb = _Blocks(scratch("ukf-bool", _NB, m, np.bool_))
        c, Wm, Wc = _merwe_weights_3(params.ukf_alpha, params.ukf_beta, params.ukf_kappa)
        Wi = float(Wc[1])  # the weight of every sigma point but the centre (Wm_i = Wc_i)
        x, P6, z = block.state, block.cov, block.z
        xo, Po = out.state_xyz, out.state_cov
        depth, nis = out.depth_before, out.nis
        applied, diverged, flags = out.applied, out.diverged, out.flags
        var_px: NDArray[np.float64] | float = (
            float(params.pixel_sigma_px) ** 2 if block.pixel_var is None else block.pixel_var
        )
        R, t, cov, pivot = camera.R, camera.t, camera.cov, camera.pivot
        obs_cov = block.obs_cov
        KR = camera.K @ R.T
        a = np.ascontiguousarray(R[:, 2])
        tcol = t[:, None]
        tmp = blk()
        bt = bb()

        # Products by constant matrices are element-wise products summed over a leading axis
        # (not matmul or einsum, whose rounding may depend on m: a landmark's result must not
        # depend on the rest of the batch).
        d = np.subtract(x, tcol, out=blk(3))  # X − t
        prod = blk(3, 3, 3)
        N0 = np.add.reduce(np.multiply(KR[:, :, None], d, out=prod[0]), axis=1, out=blk(3))
        # K3 = (0, 0, 1) (every pinhole K) makes K3 Rᵀ the optical axis a to the last bit: D
        # is then the depth, summed in the same order
        d_is_depth = KR[2].tolist() == a.tolist()
        if d_is_depth:
            np.copyto(depth, N0[2])
        else:
            np.add.reduce(np.multiply(a[:, None], d, out=prod[0, 0]), axis=0, out=depth)
        ok = np.isfinite(depth, out=bb())
        ok &= np.greater(depth, params.min_depth_m, out=bt)

        # (n + λ) P = L Lᵀ; L[i, j], its columns L_j are the sigma-point offsets
        A = np.multiply(P6, c, out=blk(6))
        L = _cholesky3(A, blk(), blk(3, 3), tmp)

        # K Rᵀ L_j: the change of (N1, N2, D) along each offset (the projection is linear)
        Q = np.add.reduce(np.multiply(KR[:, :, None, None], L, out=prod), axis=1, out=blk(3, 3))
        # shrink the spread where a sigma point would not be in front of the camera
        if d_is_depth:  # the D row is a·L_j
            aL = np.abs(Q[2], out=blk(3))
        else:
            aL = np.add.reduce(np.multiply(a[:, None, None], L, out=prod[0]), axis=0, out=blk(3))
            np.abs(aL, out=aL)
        reach = np.maximum.reduce(aL, axis=0, out=blk())  # max_j |a·L_j|
        room = np.multiply(depth, params.guard_depth_fraction, out=blk())
        np.maximum(room, params.min_depth_m, out=room)
        np.subtract(depth, room, out=room)  # depth − floor
        guard = np.greater(reach, room, out=bb())
        guard &= ok
        shrink = blk()
        shrink.fill(1.0)
        any_guard = bool(guard.any())
        if any_guard:
            np.divide(room, reach, out=shrink, where=guard)
            ok &= np.greater(shrink, 0.0, out=bt)

        # sigma points X₀ = x, X_{1+j} = x + c L_j, X_{4+j} = x − c L_j, projected
        NN = prod.reshape(27, m)[:21].reshape(3, 7, m)  # prod is no longer needed
        NN[:, 0] = N0
        np.multiply(Q, shrink, out=NN[:, 1:4])
        np.subtract(N0[:, None], NN[:, 1:4], out=NN[:, 4:7])
        NN[:, 1:4] += N0[:, None]
        Y = np.divide(NN[0:2], NN[2], out=blk(2, 7))  # (2, 7, m)
        if any_guard:  # Y_i' = Y₀ + (Y_i − Y₀) / c where the spread was shrunk
            dYg = np.subtract(Y[:, 1:], Y[:, 0:1], out=blk(2, 6))
            dYg /= shrink
            dYg += Y[:, 0:1]
            np.copyto(Y[:, 1:], dYg, where=guard)
        rz = None
        if obs_cov is None and cov is not None:
            # Rz = σ² I + (H B) Σ (H B)ᵀ with H the projection Jacobian at the mean
            J = scratch("ukf-pose", 6, 2 * m).reshape(6, 2, m)  # J[k, i]: ∂h_i/∂(pose)_k
            inv_D0 = np.divide(1.0, N0[2], out=blk())
            H = J[0:3]  # H[j, i] = ∂h_i/∂X_j = (K_i Rᵀ − h_i K3 Rᵀ)_j / D
            np.multiply(KR[2][:, None, None], Y[:, 0], out=H)
            np.subtract(KR[0:2].T[:, :, None], H, out=H)
            H *= inv_D0
            rz = _pose_noise(blk, J, x, pivot, cov)
            np.add(rz[0], var_px, out=rz[0])
            np.add(rz[2], var_px, out=rz[2])
        pr = NN  # (3, 7, m), NN is no longer needed
        np.multiply(Y, Wm[:, None], out=pr[0:2])
        ybar = np.add.reduce(pr[0:2], axis=1, out=blk(2))  # ȳ = Σ Wm_i Y_i
        dY = np.subtract(Y, ybar[:, None], out=Y)
        np.multiply(dY[0:2], dY[0], out=pr[0:2])  # uu, vu
        np.multiply(dY[1], dY[1], out=pr[2])  # vv
        pr *= Wc[:, None]
        S = np.add.reduce(pr, axis=1, out=blk(3))  # Pyy: S00 S01 S11
        # Pxy = Σ Wc_i (X_i − x)(Y_i − ȳ)ᵀ = W Σ_j L_j (dY_{1+j} − dY_{4+j})ᵀ (full spread)
        dd = np.subtract(dY[:, 1:4], dY[:, 4:7], out=blk(2, 3))
        Pxy = blk(3, 2)
        t32 = blk(3, 2)
        np.multiply(L[:, 0, None], dd[None, :, 0], out=Pxy)
        for j in (1, 2):
            Pxy += np.multiply(L[:, j, None], dd[None, :, j], out=t32)
        Pxy *= Wi
        if obs_cov is not None:  # S = Pyy + Rz
            S += obs_cov
        elif rz is not None:
            for k in range(3):
                S[k] += rz[k]
        else:
            S[0] += var_px
            S[2] += var_px
        det = np.multiply(S[0], S[2], out=blk())
        det -= np.multiply(S[1], S[1], out=tmp)
        ok &= np.isfinite(det, out=bt)
        ok &= np.greater(det, 0.0, out=bt)
        not_ok = np.logical_not(ok, out=bb())
        any_not_ok = bool(not_ok.any())
        if any_not_ok:
            np.copyto(det, 1.0, where=not_ok)
        np.divide(1.0, det, out=det)
        Si = np.multiply(S[::-1], det, out=blk(3))  # S⁻¹: i00 i01 i11 (closed form)
        np.negative(Si[1], out=Si[1])
        delta = np.subtract(z, ybar, out=blk(2))  # Δ = z − ȳ (0 where not defined)
        if any_not_ok:
            np.copyto(delta, 0.0, where=not_ok)
        w = np.multiply(Si[0:2], delta[0], out=blk(2))  # S⁻¹ Δ
        t2 = blk(2)
        w += np.multiply(Si[1:3], delta[1], out=t2)
        np.multiply(delta, w, out=t2)
        np.add(t2[0], t2[1], out=nis)  # NIS = Δᵀ S⁻¹ Δ
        if any_not_ok:
            np.copyto(nis, 0.0, where=not_ok)
        G = np.multiply(Pxy[:, 0:1], Si[0:2], out=blk(3, 2))  # K = Pxy Pyy⁻¹
        G += np.multiply(Pxy[:, 1:2], Si[1:3], out=t32)

        gated = gate(bb(), nis, ok, block.n_updates, params, bt)
        np.logical_not(gated, out=applied)
        applied &= ok

        np.multiply(G, delta, out=t32)
        np.add(t32[:, 0], t32[:, 1], out=xo)
        xo += x  # x⁺ = x + K Δ
        GS = np.multiply(G[:, 0:1], S[0:2], out=blk(3, 2))  # K S
        GS += np.multiply(G[:, 1:2], S[1:3], out=t32)
        # K S Kᵀ, into the blocks of Q and L (no longer needed)
        F = np.multiply(GS[:, None, 0], G[None, :, 0], out=Q)
        F2 = np.multiply(GS[:, None, 1], G[None, :, 1], out=L)
        F += F2
        np.add(F, F.transpose(1, 0, 2), out=F2)  # symmetrised: P⁺ = P − ½ (F + Fᵀ)
        Fu = F2.reshape(9, m).take(UPPER, axis=0, out=A)
        Fu *= 0.5
        np.subtract(P6, Fu, out=Po)  # P⁺ = P − K S Kᵀ
        fin = bb(9)
        np.isfinite(xo, out=fin[0:3])
        np.isfinite(Po, out=fin[3:9])
        finite = np.logical_and.reduce(fin, axis=0, out=bb())
        all_finite = bool(finite.all())
        store = applied if all_finite else np.logical_and(applied, finite, out=bb())
        if not store.all():
            np.logical_not(store, out=bt)
            np.copyto(xo, x, where=bt)
            np.copyto(Po, P6, where=bt)

        depth_after = out.depth_after
        np.subtract(xo, tcol, out=d)
        np.add.reduce(np.multiply(a[:, None], d, out=d), axis=0, out=depth_after)
        # behind the current camera after the update (the stored state is finite: ≤ is ~>)
        behind = np.less_equal(depth_after, 0.0, out=bb())
        behind &= store
        # diverged = ~ok | (applied & ~finite) | behind
        if any_not_ok or not all_finite:
            np.logical_not(finite, out=bt)
            bt &= applied
            np.logical_or(not_ok, bt, out=diverged)
            diverged |= behind
        else:
            np.copyto(diverged, behind)
        axis, offset, center = block.anchor_axis, block.anchor_offset, block.anchor_center
        if axis is not None and (center is not None or offset is not None):
            if offset is not None:  # a·X − a·c
                np.multiply(axis, xo, out=d)
            else:
                assert center is not None
                np.subtract(xo, center, out=d)
                d *= axis
            adepth = np.add(d[0], d[1], out=tmp)
            adepth += d[2]
            if offset is not None:
                adepth -= offset
            np.less_equal(adepth, 0.0, out=bt)
            bt &= store
            diverged |= bt
        u8 = bt.view(np.uint8)
        np.less(shrink, 1.0, out=bt)
        bt &= applied
        np.multiply(u8, np.uint8(FLAG_CHEIRALITY_GUARD), out=flags)
        flags |= np.multiply(gated.view(np.uint8), np.uint8(FLAG_GATED), out=u8)
        if any_not_ok:  # FLAG_NEGATIVE_DEPTH: behind | (~ok & ~(depth > 0))
            np.greater(depth, 0.0, out=bt)
            np.logical_not(bt, out=bt)
            bt &= not_ok
            bt |= behind
        else:
            np.copyto(bt, behind)
        flags |= np.multiply(u8, np.uint8(FLAG_NEGATIVE_DEPTH), out=u8)

        a0, a1, a2 = a.tolist()  # aᵀ P⁺ a over the upper triangle
        wa = np.array([a0 * a0, 2.0 * a0 * a1, 2.0 * a0 * a2, a1 * a1, 2.0 * a1 * a2, a2 * a2])
        var_depth = np.add.reduce(np.multiply(Po, wa[:, None], out=A), axis=0, out=tmp)
        np.maximum(var_depth, 0.0, out=var_depth)
        np.sqrt(var_depth, out=out.sigma_depth)
        if not np.isfinite(depth, out=bt).all():
            np.logical_not(bt, out=bt)
            np.copyto(depth, 0.0, where=bt)
        out.r[...] = applied
        out.r_dims[...] = 1.0
        out.innovation[...] = delta.T


def _cholesky3(
    A: NDArray[np.float64],
    fl: NDArray[np.float64],
    L: NDArray[np.float64],
    tmp: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Closed-form lower Cholesky factor of ``A`` (``(6, m)`` upper triangles) into ``L``
    ``(3, 3, m)``, pivots floored at ``1e-15 · trace``; ``fl``, ``tmp``: ``(m,)`` work rows."""
    a00, a01, a02, a11, a12, a22 = A
    np.add(a00, a11, out=fl)
    fl += a22
    np.maximum(fl, 1e-300, out=fl)
    fl *= 1e-15
    L[0, 1:] = 0.0
    L[1, 2] = 0.0
    l00, l10, l20, l11, l21, l22 = L[0, 0], L[1, 0], L[2, 0], L[1, 1], L[2, 1], L[2, 2]
    np.maximum(a00, fl, out=l00)
    np.sqrt(l00, out=l00)
    np.divide(A[1:3], l00, out=L[1:3, 0])  # l10, l20
    np.multiply(l10, l10, out=l11)
    np.subtract(a11, l11, out=l11)
    np.maximum(l11, fl, out=l11)
    np.sqrt(l11, out=l11)
    np.multiply(l20, l10, out=l21)
    np.subtract(a12, l21, out=l21)
    l21 /= l11
    np.multiply(l20, l20, out=l22)
    np.subtract(a22, l22, out=l22)
    l22 -= np.multiply(l21, l21, out=tmp)
    np.maximum(l22, fl, out=l22)
    np.sqrt(l22, out=l22)
    return L


def _pose_noise(
    blk: _Blocks,
    J: NDArray[np.float64],
    x: NDArray[np.float64],
    pivot: NDArray[np.float64],
    cov: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``(H B) Σ (H B)ᵀ`` as ``(3, m)`` rows ``Rz00 Rz01 Rz11``, px².

    :func:`~ratkf_cli.estimation.update.pose_noise` on blocks: ``J`` ``(6, 2, m)``
    (``J[k, i]`` for pixel coordinate ``i``) holds ``H`` (``∂h/∂X``, px/m) in rows ``0:3``
    on entry; rows ``3:6`` receive ``−(H_i × e) = H_a e_b − H_b e_a`` (``e = X − pivot``),
    the sign of the whole ``J`` being irrelevant in ``J Σ Jᵀ``.
    """
    m = J.shape[2]
    e = np.subtract(x, pivot[:, None], out=blk(3))
    t = blk(2)
    for row, (ha, eb, hb, ea) in ((3, (2, 1, 1, 2)), (4, (0, 2, 2, 0)), (5, (1, 0, 0, 1))):
        np.multiply(J[ha], e[eb], out=J[row])
        J[row] -= np.multiply(J[hb], e[ea], out=t)
    SJ = scratch("ukf-pose-sj", 6, 2 * m)
    np.matmul(cov, J.reshape(6, 2 * m), out=SJ)  # Σ Jᵀ
    SJ3 = SJ.reshape(6, 2, m)
    rz = blk(3)
    # (J Σ Jᵀ)_ab = Σ_k J[k, a] (Σ J)[k, b], summed in order (not einsum: see UkfKernel)
    p01 = np.multiply(J[:, 0], SJ3[:, 1], out=blk(6))
    np.add.reduce(p01, axis=0, out=rz[1])  # _01
    np.add.reduce(np.multiply(J, SJ3, out=SJ3), axis=0, out=rz[0::2])  # _00, _11
    return rz


class UkfFilterBank(LandmarkFilterBank):
    """Cartesian landmarks updated with the unscented transform (:class:`UkfKernel`).

    Same initialisation, storage and output as ``ekf``/``rational``; costs more per update
    (seven projections, a Cholesky factor per landmark).
    """

    METHODS = ("ukf",)
    _KERNELS: ClassVar[dict[str, Kernel]] = {"ukf": UkfKernel()}
