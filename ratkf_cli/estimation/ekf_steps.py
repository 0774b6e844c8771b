"""The Kalman steps shared by the element-wise EKF kernels (Cartesian and inverse depth).

Every function works on the ``(m,)`` rows of one chunk (see
:mod:`~ratkf_cli.estimation.kernel`): rows come from a :class:`~ratkf_cli.estimation.scratch.Rows`
allocator and results are written with ``out=`` arithmetic (no allocation). The state is
three rows ``y``, the covariance its upper triangle ``P6``; the observation is a pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.kernel import FULL, UPPER, ComponentStep
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.records import FLAG_CHEIRALITY_GUARD, FLAG_CORRECTED, FLAG_GATED
from ratkf_cli.estimation.scratch import Rows, scratch

#: Rows of ``H`` (``u``, ``v``) and of ``P Hᵀ`` (``pu``, ``pv``) of ``s00``, ``s01``, ``s11``.
_S_ROWS_H = np.array([0, 0, 1])
_S_ROWS_PHT = np.array([0, 1, 1])

__all__ = ["Gain", "Work", "apply_step", "gate", "kalman_gain", "lin2", "lin3", "pose_noise"]


def lin3(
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
    lin2(out, tmp, c0, a0, c1, a1)
    np.multiply(c2, a2, out=tmp)
    out += tmp
    return out


def lin2(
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
class Work:
    """The work rows of one chunk: float and bool row allocators and three scratch rows."""

    new: Rows
    newb: Rows
    tmp: NDArray[np.float64]
    tmp2: NDArray[np.float64]
    bt: NDArray[np.bool_]

    @classmethod
    def of(cls, new: Rows, newb: Rows) -> Work:
        """Take ``tmp``, ``tmp2`` (from ``new``) and ``bt`` (from ``newb``), in that order."""
        return cls(new=new, newb=newb, tmp=new(), tmp2=new(), bt=newb())


@dataclass(slots=True, eq=False)
class Gain:
    """Work rows of one chunk shared by the Kalman steps (see :func:`kalman_gain`): ``pu``,
    ``pv`` and ``sx`` are ``(3, m)`` blocks of a scratch array of their own (not rows of
    the chunk's allocator: never given back to it)."""

    pu: NDArray[np.float64]
    pv: NDArray[np.float64]
    s00: NDArray[np.float64]
    s01: NDArray[np.float64]
    s11: NDArray[np.float64]
    i00: NDArray[np.float64]
    i01: NDArray[np.float64]
    i11: NDArray[np.float64]
    du: NDArray[np.float64]
    dv: NDArray[np.float64]
    sx: NDArray[np.float64]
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
    w: Work,
    H: list[NDArray[np.float64]] | NDArray[np.float64],
    P6: NDArray[np.float64],
    rz: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None,
    var_px: NDArray[np.float64] | float,
    z: tuple[NDArray[np.float64], NDArray[np.float64]],
    h: tuple[NDArray[np.float64], NDArray[np.float64]],
    ok: NDArray[np.bool_],
    nis: NDArray[np.float64],
) -> Gain:
    """``P Hᵀ``, ``S``, ``S⁻¹``, ``Δ``, the NIS and the full step ``s = G Δ`` of one chunk.

    ``H`` holds the six rows ``Hu0 Hu1 Hu2 Hv0 Hv1 Hv2``, ``P6`` the ``(6, m)`` upper triangle of
    ``P``, ``z`` the observed pixel rows ``u, v`` and ``h`` the predicted ones. ``ok`` is
    and-ed in place with ``S`` finite and positive definite; ``Gain.not_ok`` (a new bool
    row) receives its negation; ``nis`` receives ``Δᵀ S⁻¹ Δ`` (0 where not ``ok``).
    """
    # Long: the gain of a chunk as in-place steps whose rounding the bit-identical tests pin
    new, tmp, bt = w.new, w.tmp, w.bt
    not_ok = w.newb()
    zu, zv = z
    hu, hv = h
    m = tmp.shape[0]
    # (3, m) and (2, 3, m) blocks: the same element-wise products and sums in the same
    # order as row by row (lin3, lin2), in a third of the numpy calls
    ws = scratch("ekf-gain", 54, m)
    Pf = np.take(P6, FULL, axis=0, out=ws[0:9]).reshape(3, 3, m)  # Pf[j]: P's column j
    Hs = H if isinstance(H, np.ndarray) else np.stack(H, out=ws[48:54])
    Hs = Hs.reshape(2, 3, m)  # Hs[a, j]: row a (u, v) of H
    # P Hᵀ: columns pu (for u) and pv (for v): puv[a, i] = Σ_j P_ij H_aj
    puv, t23 = ws[15:21].reshape(2, 3, m), ws[9:15].reshape(2, 3, m)
    np.multiply(Pf[0][None], Hs[:, 0, None], out=puv)
    puv += np.multiply(Pf[1][None], Hs[:, 1, None], out=t23)
    puv += np.multiply(Pf[2][None], Hs[:, 2, None], out=t23)
    pu, pv = puv[0], puv[1]
    # S = H P Hᵀ + Rz   (paper eq. 1),  Rz = σ² I + (H B) Σ (H B)ᵀ;
    # s00, s01, s11 = Hu·pu, Hu·pv, Hv·pv
    ha = np.take(Hs, _S_ROWS_H, axis=0, out=ws[21:30].reshape(3, 3, m))
    pb = np.take(puv, _S_ROWS_PHT, axis=0, out=ws[30:39].reshape(3, 3, m))
    s3, t3 = ws[39:42], ws[42:45]
    np.multiply(ha[:, 0], pb[:, 0], out=s3)
    s3 += np.multiply(ha[:, 1], pb[:, 1], out=t3)
    s3 += np.multiply(ha[:, 2], pb[:, 2], out=t3)
    s00, s01, s11 = s3[0], s3[1], s3[2]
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
    w0 = lin2(new(), tmp, i00, du, i01, dv)  # S⁻¹ Δ
    w1 = lin2(new(), tmp, i01, du, i11, dv)
    lin2(nis, tmp, du, w0, dv, w1)  # NIS = Δᵀ S⁻¹ Δ
    sx = np.multiply(pu, w0, out=ws[45:48])  # s = G Δ
    sx += np.multiply(pv, w1, out=t3)
    new.free(w0, w1)
    return Gain(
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


def gate(
    gated: NDArray[np.bool_],
    nis: NDArray[np.float64],
    ok: NDArray[np.bool_],
    n_updates: NDArray[np.integer] | None,
    params: FilterParams,
    bt: NDArray[np.bool_],
) -> NDArray[np.bool_]:
    """The NIS gate into ``gated`` (``(m,)`` bool): ``ok``, at least ``gate_min_updates``
    updates so far, and not ``nis ≤ gate_nis`` (NaN is gated); ``bt`` is a work row."""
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
    return gated


def apply_step(
    w: Work,
    g: Gain,
    y: tuple[NDArray[np.float64], ...],
    P6: NDArray[np.float64],
    ok: NDArray[np.bool_],
    guarded: NDArray[np.bool_],
    params: FilterParams,
    n_updates: NDArray[np.integer] | None,
    out: ComponentStep,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Gate, then ``y⁺ = y + r s`` and ``P⁺ = P − r G H P`` (Joseph form) into ``out``.

    ``out.nis`` and ``out.r`` hold the NIS and the coefficient on entry. Sets
    ``out.applied`` (``ok`` and not gated), zeroes ``out.r`` where not applied, writes the
    ``FLAG_CORRECTED | FLAG_CHEIRALITY_GUARD | FLAG_GATED`` bits into ``out.flags``, and
    keeps the prior state where the update is not applied or not finite.

    Returns:
        ``(store, finite)``: the new state was stored; the updated state was finite.
    """
    newb, tmp, bt = w.newb, w.tmp, w.bt
    nis, r, applied, flags = out.nis, out.r, out.applied, out.flags
    yo = [out.state_xyz[k] for k in range(3)]
    q6 = out.state_cov
    Po = [q6[k] for k in range(6)]
    gated = gate(newb(), nis, ok, n_updates, params, bt)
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
    # G = P Hᵀ S⁻¹: rows g_i = (gu_i, gv_i); P Hᵀ: rows p_i = (pu_i, pv_i). Each quantity
    # is one (3, m) block (or (3, 3, m) for the products g_i·p_j): the same element-wise
    # operations in the same order as row by row, in a fifth of the numpy calls.
    m = r.shape[0]
    ws = scratch("ekf-apply", 3 * 7 + 9 * 3, m)
    GU, GV, EU, EV, T3 = (ws[3 * k : 3 * k + 3] for k in range(5))
    PU, PV = g.pu, g.pv
    np.multiply(PU, g.i00, out=GU)
    GU += np.multiply(PV, g.i01, out=T3)
    np.multiply(PU, g.i01, out=GV)
    GV += np.multiply(PV, g.i11, out=T3)
    # e_i = g_i S − p_i: zero for the exact optimal gain, the rounding of G otherwise
    np.multiply(GU, g.s00, out=EU)
    EU += np.multiply(GV, g.s01, out=T3)
    EU -= PU
    np.multiply(GU, g.s01, out=EV)
    EV += np.multiply(GV, g.s11, out=T3)
    EV -= PV
    # P⁺ = P − Ω H P = P − r G H P                                    (paper eq. 11)
    # is evaluated as (1 − r) P + r P_J, P_J the Joseph form of P − G H P:
    #   P_J = (I − G H) P (I − G H)ᵀ + G Rz Gᵀ = P − G Uᵀ − U Gᵀ + G S Gᵀ   (U = P Hᵀ)
    #       = P − g_i·p_j + e_i·g_j      (entry i, j; since G S = U + E)
    # For the optimal G both are the same matrix (E = 0 exactly), but P_J is first-order
    # insensitive to rounding in G = P Hᵀ S⁻¹, whose relative error grows with cond(S);
    # the plain P − G H P loses positive semi-definiteness when ‖H P Hᵀ‖ ≫ Rz (measured:
    # 1e-3 px noise). Upper triangle only, mirrored by the reader: symmetric by construction.
    gp9, eg9, t9 = ws[21:30], ws[30:39], ws[39:48]
    gp, eg, t33 = gp9.reshape(3, 3, m), eg9.reshape(3, 3, m), t9.reshape(3, 3, m)
    np.multiply(GU[:, None], PU[None, :], out=gp)  # g_i·p_j
    gp += np.multiply(GV[:, None], PV[None, :], out=t33)
    np.multiply(EU[:, None], GU[None, :], out=eg)  # e_i·g_j
    eg += np.multiply(EV[:, None], GV[None, :], out=t33)
    gp -= eg
    gp9.take(UPPER, axis=0, out=q6)
    q6 *= r
    np.subtract(P6, q6, out=q6)  # P − r (P − P_J)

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
