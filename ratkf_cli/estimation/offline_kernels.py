"""Vectorised kernels of the offline solver (:mod:`ratkf_cli.estimation.offline`).

The sightings of a problem are held sorted by landmark in component rows (``S`` last), so
every per-sighting quantity is a contiguous row and every per-landmark sum is one
``np.add.reduceat``; the work is done in pieces of :data:`CHUNK_SIGHTINGS` sightings so
the temporaries stay in the CPU cache. The parameters of a landmark are ``θ = (X, v)``:
the point (m) and a tracker-drift velocity (px per image, 0 without a drift model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CHUNK_SIGHTINGS",
    "Cameras",
    "Evaluation",
    "Gathered",
    "Sightings",
    "dlt",
    "evaluate",
    "gather",
    "inv3",
    "scatter",
    "select",
    "solve5",
    "subset",
    "weights",
]

#: Sightings per piece of the vectorised evaluation (cache blocking, see :func:`chunks`).
CHUNK_SIGHTINGS = 16384


@dataclass(frozen=True, slots=True, eq=False)
class Cameras:
    """``C`` camera poses of a problem.

    Attributes:
        KR: ``(C, 3, 3)`` ``K Rᵀ`` (intrinsics times world → camera rotation), px.
        center_w: ``(C, 3)`` camera centres, world, m.
        pose_cov: ``(C, 6, 6)`` pose covariance (``δt`` m, ``δθ`` rad; zeros for a pose
            without one) or ``None`` when no pose has one.
        pivot_w: ``(C, 3)`` pivots of the rotation perturbation, world, m.
    """

    KR: NDArray[np.float64]
    center_w: NDArray[np.float64]
    pose_cov: NDArray[np.float64] | None
    pivot_w: NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class Sightings:
    """``S`` sightings of ``M`` landmarks.

    Attributes:
        landmark: ``(S,)`` landmark index in ``[0, M)``; the first sighting of a landmark
            (in this order) is its reference (first camera).
        camera: ``(S,)`` camera index into :class:`Cameras`.
        z_px: ``(S, 2)`` undistorted pixels (ideal pinhole of ``K``).
        pixel_var: ``(S,)`` white pixel variance per coordinate, px² (with the drift
            model of :func:`solve_landmarks` the age term is not in it).
        age: ``(S,)`` images since the landmark's first sighting (0 at the first), for the
            tracker-drift model; ``None``: no drift term.
    """

    landmark: NDArray[np.intp]
    camera: NDArray[np.intp]
    z_px: NDArray[np.float64]
    pixel_var: NDArray[np.float64]
    age: NDArray[np.float64] | None = None


def inv3(A: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Inverse ``(M, 3, 3)`` of symmetric ``(M, 3, 3)`` matrices by cofactors, and ``det``.

    A singular matrix gives non-finite or huge entries, never an exception.
    """
    a, b, c = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2]
    d, e, f = A[:, 1, 1], A[:, 1, 2], A[:, 2, 2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    out = np.empty_like(A)
    out[:, 0, 0] = c00
    out[:, 0, 1] = out[:, 1, 0] = c01
    out[:, 0, 2] = out[:, 2, 0] = c02
    out[:, 1, 1] = a * f - c * c
    out[:, 1, 2] = out[:, 2, 1] = b * c - a * e
    out[:, 2, 2] = a * d - b * b
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        out /= det[:, None, None]
    return out, det


@dataclass(frozen=True, slots=True, eq=False)
class Gathered:
    """Per-sighting rows of a problem, sorted by landmark (component rows, ``S`` last).

    ``kr`` ``(9, S)`` ``K Rᵀ`` row-major, ``c`` ``(3, S)`` centres, ``z`` ``(2, S)``,
    ``var`` ``(S,)``, ``cov`` ``(6, 6, S)`` or one ``(6, 6)`` for every sighting or
    ``None``, ``pivot`` ``(3, S)``; ``starts`` ``(M,)`` first row of each landmark;
    ``w`` ``(3, S)`` the entries 00, 01, 11 of ``R⁻¹`` (pixel and pose noise, frozen at a
    point by :func:`weights`), or ``None``: ``1 / var`` (no pose covariance); ``age``
    ``(S,)`` or ``None`` (no drift velocity) and ``drift_prec`` ``1 / δ²`` its prior.
    """

    landmark: NDArray[np.intp]
    starts: NDArray[np.intp]
    kr: NDArray[np.float64]
    c: NDArray[np.float64]
    z: NDArray[np.float64]
    var: NDArray[np.float64]
    cov: NDArray[np.float64] | None
    pivot: NDArray[np.float64] | None
    w: NDArray[np.float64] | None = None
    age: NDArray[np.float64] | None = None
    drift_prec: float = 1.0


@dataclass(frozen=True, slots=True, eq=False)
class Evaluation:
    """Normal equations of every landmark at one point ``θ = (X, v)``: ``(M,)`` cost,
    ``(M, 5, 5)`` information ``A``, ``(M, 5)`` gradient ``g``, ``(M,)`` closest depth."""

    cost: NDArray[np.float64]
    A: NDArray[np.float64]
    g: NDArray[np.float64]
    min_depth: NDArray[np.float64]


def select(ok: NDArray[np.bool_], a: Evaluation, b: Evaluation) -> Evaluation:
    """``a`` where ``ok``, else ``b``."""
    return Evaluation(
        cost=np.where(ok, a.cost, b.cost),
        A=np.where(ok[:, None, None], a.A, b.A),
        g=np.where(ok[:, None], a.g, b.g),
        min_depth=np.where(ok, a.min_depth, b.min_depth),
    )


def _cross(u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``u × v`` of ``(3, S)`` column vectors (``np.cross(u, v, axis=0)``, without its
    axis bookkeeping)."""
    out = np.empty_like(u)
    out[0] = u[1] * v[2] - u[2] * v[1]
    out[1] = u[2] * v[0] - u[0] * v[2]
    out[2] = u[0] * v[1] - u[1] * v[0]
    return out


def _pose_noise(
    H0: NDArray[np.float64], H1: NDArray[np.float64], a: NDArray[np.float64], s: Gathered
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``J Σ Jᵀ`` (its 00, 01, 11 entries, ``(S,)`` each) of the pose covariance.

    ``J = [−H, H skew(a)]`` (:func:`~ratkf_cli.estimation.observation.pose_jacobian`), with
    ``H0``, ``H1`` ``(3, S)`` the rows of ``H`` and ``a = X − pivot`` ``(3, S)``.
    """
    J0 = np.concatenate((-H0, _cross(H0, a)), axis=0)  # (6, S)
    J1 = np.concatenate((-H1, _cross(H1, a)), axis=0)
    cov = s.cov if s.cov is not None else np.zeros((6, 6))
    if cov.ndim == 2:  # one covariance for every pose: a BLAS product
        U0, U1 = cov @ J0, cov @ J1
    else:
        U0 = np.einsum("kls,ls->ks", cov, J0)
        U1 = np.einsum("kls,ls->ks", cov, J1)
    return (U0 * J0).sum(axis=0), (U0 * J1).sum(axis=0), (U1 * J1).sum(axis=0)


def _project(theta: NDArray[np.float64], s: Gathered) -> tuple[NDArray[np.float64], ...]:
    """Per sighting at ``θ`` ``(M, 5)`` (point, drift velocity): ``Xs`` ``(3, S)``, residual
    rows ``r0``, ``r1`` (``z − h(X) − age v``), Jacobian rows ``H0``, ``H1`` ``(3, S)`` and
    the denominator ``D`` ``(S,)``."""
    drift = s.age is not None  # without a drift model only the point is gathered
    T = np.ascontiguousarray(theta[:, : 5 if drift else 3].T).take(s.landmark, axis=1)
    Xs = T[:3]
    d = Xs - s.c
    k = s.kr
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # (N1, N2, D) = K Rᵀ (X − t)
        N0 = k[0] * d[0] + k[1] * d[1] + k[2] * d[2]
        N1 = k[3] * d[0] + k[4] * d[1] + k[5] * d[2]
        D = k[6] * d[0] + k[7] * d[1] + k[8] * d[2]
        inv_D = 1.0 / D
        h0, h1 = N0 * inv_D, N1 * inv_D
        # H = (1/D) [K1 − u K3; K2 − v K3] Rᵀ
        H0 = (k[0:3] - h0 * k[6:9]) * inv_D
        H1 = (k[3:6] - h1 * k[6:9]) * inv_D
    r0, r1 = s.z[0] - h0, s.z[1] - h1
    if drift:  # the track's drift, age × v
        assert s.age is not None
        r0 -= s.age * T[3]
        r1 -= s.age * T[4]
    return Xs, r0, r1, H0, H1, D


def _weights_one(X: NDArray[np.float64], s: Gathered) -> NDArray[np.float64] | None:
    """``R⁻¹`` entries 00, 01, 11 ``(3, S)`` at ``X`` with the pose noise (``None``: none)."""
    if s.cov is None or s.pivot is None:
        return None
    Xs, _, _, H0, H1, _ = _project(X, s)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        p00, p01, p11 = _pose_noise(H0, H1, Xs - s.pivot, s)
        R00, R01, R11 = s.var + p00, p01, s.var + p11
        det = R00 * R11 - R01 * R01
        return np.stack((R11 / det, -R01 / det, R00 / det))


#: Flat indices of the 3×3 point block in a 5×5 ``A``, and the rows of the sums (00, 01,
#: 02, 11, 12, 22) that fill them (:func:`_evaluate_one`).
_POINT_BLOCK = np.array([0, 1, 2, 5, 6, 7, 10, 11, 12])
_POINT_BLOCK_SUMS = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])


def _evaluate_one(theta: NDArray[np.float64], s: Gathered) -> Evaluation:
    """Cost, information ``A``, gradient ``g`` and closest depth of every landmark at
    ``θ`` ``(M, 5)``, with the weights of ``s``.

    The residual Jacobian is ``[H, age I₂]`` (point, drift velocity); the velocity has the
    prior ``N(0, I / drift_prec)`` (without a drift model it stays 0: ``A_vv = I``).
    """
    _, r0, r1, H0, H1, D = _project(theta, s)
    drift = s.age is not None
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if s.w is not None:
            w00, w01, w11 = s.w
        else:
            w00 = w11 = 1.0 / s.var
            w01 = np.zeros_like(s.var)
        WH0 = w00 * H0 + w01 * H1  # rows of R⁻¹ H
        WH1 = w01 * H0 + w11 * H1
        Wr0 = w00 * r0 + w01 * r1  # R⁻¹ r
        Wr1 = w01 * r0 + w11 * r1
        comps = np.empty((21 if drift else 10, H0.shape[1]))
        for n, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
            comps[n] = H0[i] * WH0[j] + H1[i] * WH1[j]  # A_XX = Hᵀ R⁻¹ H
        comps[6:9] = H0 * Wr0 + H1 * Wr1  # g_X = Hᵀ R⁻¹ r
        comps[9] = r0 * Wr0 + r1 * Wr1  # rᵀ R⁻¹ r
        if s.age is not None:
            a = s.age
            comps[10:13] = a * WH0  # A_Xv[:, 0] = age (R⁻¹ H)ᵀ row 0
            comps[13:16] = a * WH1
            a2 = a * a
            comps[16], comps[17], comps[18] = a2 * w00, a2 * w01, a2 * w11  # A_vv
            comps[19], comps[20] = a * Wr0, a * Wr1  # g_v
    sums = np.add.reduceat(comps, s.starts, axis=1)
    m = sums.shape[1]
    A = np.zeros((m, 5, 5))
    A.reshape(m, 25)[:, _POINT_BLOCK] = sums[_POINT_BLOCK_SUMS].T  # A_XX, both triangles
    g = np.zeros((m, 5))
    g[:, :3] = sums[6:9].T
    cost = sums[9].copy()
    if drift:
        V = theta[:, 3:5]
        A[:, 0:3, 3] = A[:, 3, 0:3] = sums[10:13].T
        A[:, 0:3, 4] = A[:, 4, 0:3] = sums[13:16].T
        A[:, 3, 3] = sums[16] + s.drift_prec
        A[:, 3, 4] = A[:, 4, 3] = sums[17]
        A[:, 4, 4] = sums[18] + s.drift_prec
        g[:, 3] = sums[19] - s.drift_prec * V[:, 0]  # the prior pulls v to 0
        g[:, 4] = sums[20] - s.drift_prec * V[:, 1]
        cost += s.drift_prec * (V * V).sum(axis=1)
    else:
        A[:, 3, 3] = A[:, 4, 4] = 1.0
    min_depth = np.minimum.reduceat(np.where(np.isfinite(D), D, -np.inf), s.starts)
    cost = np.where(np.isfinite(cost), cost, np.inf)
    return Evaluation(cost=cost, A=A, g=g, min_depth=min_depth)


def solve5(
    A: NDArray[np.float64], g: NDArray[np.float64], drift: bool = True
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``A⁻¹ g`` ``(M, 5)`` and the point block of ``A⁻¹`` ``(M, 3, 3)`` (the marginal
    covariance of the point) by the Schur complement of the velocity block.

    ``drift=False`` (no drift model: the velocity block is diagonal and uncoupled, ``g``'s
    velocity part 0) solves the point block alone: the same numbers, fewer operations.
    """
    if not drift:
        C3, _ = inv3(A[:, :3, :3])
        step = np.zeros_like(g)
        with np.errstate(invalid="ignore", over="ignore"):
            step[:, :3] = np.einsum("mij,mj->mi", C3, g[:, :3])
        return step, C3
    Axx, Axv, Avv = A[:, :3, :3], A[:, :3, 3:], A[:, 3:, 3:]
    det = Avv[:, 0, 0] * Avv[:, 1, 1] - Avv[:, 0, 1] * Avv[:, 1, 0]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        Avv_inv = (
            np.stack(
                (
                    np.stack((Avv[:, 1, 1], -Avv[:, 0, 1]), -1),
                    np.stack((-Avv[:, 1, 0], Avv[:, 0, 0]), -1),
                ),
                axis=1,
            )
            / det[:, None, None]
        )
        B = Axv @ Avv_inv  # (M, 3, 2)
        S = Axx - B @ Axv.transpose(0, 2, 1)
        S = 0.5 * (S + S.transpose(0, 2, 1))
        C, _ = inv3(S)
        gx = g[:, :3] - np.einsum("mij,mj->mi", B, g[:, 3:])
        dx = np.einsum("mij,mj->mi", C, gx)
        dv = np.einsum("mij,mj->mi", Avv_inv, g[:, 3:] - np.einsum("mji,mj->mi", Axv, dx))
    return np.concatenate((dx, dv), axis=1), C


def _dlt_one(s: Gathered) -> NDArray[np.float64]:
    """Linear (inhomogeneous DLT) triangulation ``(M, 3)`` of every landmark.

    Rows ``u P₃ − P₁`` and ``v P₃ − P₂`` of ``P = [K Rᵀ | −K Rᵀ t]`` in coordinates
    relative to the landmark's first camera centre ``o``, each scaled to a unit 3-vector
    part, solved in least squares ``A₃ Y = −a₄`` (``X = o + Y``). Non-finite or huge where
    the rays are parallel (a point at infinity); the caller checks.
    """
    o = s.c[:, s.starts].take(s.landmark, axis=1)  # first camera centre, per sighting
    k = s.kr
    dc = o - s.c
    P4 = [k[3 * i] * dc[0] + k[3 * i + 1] * dc[1] + k[3 * i + 2] * dc[2] for i in range(3)]
    rows = []
    for coord, i in ((0, 0), (1, 1)):
        a3 = s.z[coord] * k[6:9] - k[3 * i : 3 * i + 3]  # (3, S)
        a4 = s.z[coord] * P4[2] - P4[i]
        inv_n = 1.0 / np.sqrt((a3 * a3).sum(axis=0))
        rows.append((a3 * inv_n, a4 * inv_n))
    comps = np.empty((9, s.landmark.shape[0]))
    pairs = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    for n, (i, j) in enumerate(pairs):
        comps[n] = rows[0][0][i] * rows[0][0][j] + rows[1][0][i] * rows[1][0][j]
    for i in range(3):
        comps[6 + i] = -(rows[0][0][i] * rows[0][1] + rows[1][0][i] * rows[1][1])
    sums = np.add.reduceat(comps, s.starts, axis=1)
    N = np.empty((sums.shape[1], 3, 3))
    N[:, 0, 0], N[:, 0, 1], N[:, 0, 2] = sums[0], sums[1], sums[2]
    N[:, 1, 0], N[:, 1, 1], N[:, 1, 2] = sums[1], sums[3], sums[4]
    N[:, 2, 0], N[:, 2, 1], N[:, 2, 2] = sums[2], sums[4], sums[5]
    Ninv, _ = inv3(N)
    with np.errstate(invalid="ignore", over="ignore"):
        Y = np.einsum("mij,mj->mi", Ninv, sums[6:9].T)
    X: NDArray[np.float64] = s.c[:, s.starts].T + Y
    return X


def gather(
    sightings: Sightings, cameras: Cameras, m: int
) -> tuple[Gathered, NDArray[np.intp], NDArray[np.int64]]:
    """Sort the sightings by landmark and gather their camera rows.

    Returns the problem over the landmarks that have sightings, their indices ``(k,)`` and
    the sighting count of every landmark ``(m,)``.
    """
    lm_all = np.asarray(sightings.landmark, dtype=np.intp)
    order = np.argsort(lm_all, kind="stable")
    lm = lm_all[order]
    counts = np.bincount(lm, minlength=m)
    present = np.flatnonzero(counts > 0)
    compact = np.cumsum(counts > 0) - 1  # landmark → row among the present ones
    cam = np.asarray(sightings.camera, dtype=np.intp)[order]
    cov = cameras.pose_cov
    cov_s: NDArray[np.float64] | None = None
    if cov is not None:
        used = np.unique(cam)
        same = bool((cov[used] == cov[used[0]]).all()) if used.size else True
        cov_s = cov[used[0]] if same and used.size else np.moveaxis(cov[cam], 0, -1)
    s = Gathered(
        landmark=compact[lm],
        starts=np.searchsorted(lm, present).astype(np.intp),
        kr=np.ascontiguousarray(cameras.KR.reshape(-1, 9)[cam].T),
        c=np.ascontiguousarray(cameras.center_w[cam].T),
        z=np.ascontiguousarray(np.asarray(sightings.z_px, dtype=np.float64)[order].T),
        var=np.asarray(sightings.pixel_var, dtype=np.float64)[order],
        cov=cov_s,
        pivot=None if cov is None else np.ascontiguousarray(cameras.pivot_w[cam].T),
    )
    return s, present, counts.astype(np.int64)


def subset(s: Gathered, rows: NDArray[np.intp]) -> tuple[Gathered, NDArray[np.intp]]:
    """The problem of landmark ``rows`` only (sorted), and their sighting indices."""
    ends = np.append(s.starts[1:], s.landmark.shape[0])
    n = ends[rows] - s.starts[rows]
    new_starts = np.concatenate(([0], np.cumsum(n)[:-1])).astype(np.intp)
    idx = np.repeat(s.starts[rows] - new_starts, n) + np.arange(int(n.sum()))
    cov = s.cov
    sub = Gathered(
        landmark=np.repeat(np.arange(rows.shape[0]), n),
        starts=new_starts,
        kr=s.kr[:, idx],
        c=s.c[:, idx],
        z=s.z[:, idx],
        var=s.var[idx],
        cov=None if cov is None else (cov if cov.ndim == 2 else cov[:, :, idx]),
        pivot=None if s.pivot is None else s.pivot[:, idx],
        w=None if s.w is None else s.w[:, idx],
        age=None if s.age is None else s.age[idx],
        drift_prec=s.drift_prec,
    )
    return sub, idx


def scatter(part: Evaluation, rows: NDArray[np.intp], whole: Evaluation) -> Evaluation:
    """``whole`` with ``part`` (of ``rows``) written in (copies)."""
    cost, A, g, md = whole.cost.copy(), whole.A.copy(), whole.g.copy(), whole.min_depth.copy()
    cost[rows], A[rows], g[rows], md[rows] = part.cost, part.A, part.g, part.min_depth
    return Evaluation(cost, A, g, md)


def chunks(s: Gathered) -> list[tuple[slice, Gathered]]:
    """``s`` cut at landmark boundaries into pieces of about :data:`CHUNK_SIGHTINGS`
    sightings (views, no copies): the temporaries of a piece stay in the CPU cache."""
    n = s.landmark.shape[0]
    if n <= CHUNK_SIGHTINGS:
        return [(slice(0, s.starts.shape[0]), s)]
    cuts = np.unique(np.searchsorted(s.starts, np.arange(0, n, CHUNK_SIGHTINGS)))
    bounds = [*cuts.tolist(), s.starts.shape[0]]
    out = []
    for l0, l1 in zip(bounds[:-1], bounds[1:], strict=True):
        a = int(s.starts[l0])
        b = int(s.starts[l1]) if l1 < s.starts.shape[0] else n
        cov = s.cov
        out.append(
            (
                slice(l0, l1),
                Gathered(
                    landmark=s.landmark[a:b] - l0,
                    starts=s.starts[l0:l1] - a,
                    kr=s.kr[:, a:b],
                    c=s.c[:, a:b],
                    z=s.z[:, a:b],
                    var=s.var[a:b],
                    cov=None if cov is None else (cov if cov.ndim == 2 else cov[:, :, a:b]),
                    pivot=None if s.pivot is None else s.pivot[:, a:b],
                    w=None if s.w is None else s.w[:, a:b],
                    age=None if s.age is None else s.age[a:b],
                    drift_prec=s.drift_prec,
                ),
            )
        )
    return out


def evaluate(X: NDArray[np.float64], s: Gathered) -> Evaluation:
    """:func:`_evaluate_one`, piece by piece (:func:`chunks`)."""
    parts = [_evaluate_one(X[sl], sub) for sl, sub in chunks(s)]
    if len(parts) == 1:
        return parts[0]
    return Evaluation(
        cost=np.concatenate([p.cost for p in parts]),
        A=np.concatenate([p.A for p in parts]),
        g=np.concatenate([p.g for p in parts]),
        min_depth=np.concatenate([p.min_depth for p in parts]),
    )


def weights(X: NDArray[np.float64], s: Gathered) -> NDArray[np.float64] | None:
    """:func:`_weights_one`, piece by piece (:func:`chunks`)."""
    if s.cov is None or s.pivot is None:
        return None
    parts = [_weights_one(X[sl], sub) for sl, sub in chunks(s)]
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)  # type: ignore[arg-type]


def dlt(s: Gathered) -> NDArray[np.float64]:
    """:func:`_dlt_one`, piece by piece (:func:`chunks`)."""
    return np.concatenate([_dlt_one(sub) for _, sub in chunks(s)])
