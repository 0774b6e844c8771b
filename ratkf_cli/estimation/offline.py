"""Offline reference: multi-view least-squares triangulation of many landmarks at once.

With the camera poses given, the maximum-likelihood position of a landmark is the point
that minimises the weighted reprojection error of *all* its sightings::

    X* = argmin Σₖ rₖᵀ Rₖ⁻¹ rₖ,   rₖ = zₖ − h(X; camera k)

with the same noise model as the filters (:mod:`ratkf_cli.estimation.noise`): pixel
variance ``σpx² + (δ k)²`` for the sighting ``k`` images after the first, plus the pose
covariance carried through the projection Jacobian, ``Rₖ = σ²(k) I + Jₖ Σₖ Jₖᵀ``
(:func:`~ratkf_cli.estimation.observation.pose_jacobian`). Its covariance is the inverse
information at the optimum, ``C = (Σₖ Hₖᵀ Rₖ⁻¹ Hₖ)⁻¹`` (the Cramér–Rao bound of the model).

:func:`solve_landmarks` solves every landmark of a problem in one vectorised
Levenberg–Marquardt loop (3 parameters per landmark, no Python loop over landmarks):

1. **Initialisation**: linear (DLT) triangulation, the smallest eigenvector of the
   per-landmark 4×4 normal matrix of the rows ``u P₃ − P₁``, ``v P₃ − P₂`` (unit rows,
   coordinates relative to the first camera centre). A DLT point at infinity or behind a
   camera that saw it falls back to the caller's point (the undelayed initial point).
2. **Levenberg–Marquardt**: ``(A + λ diag A) δ = g`` with ``A = Σ Hᵀ R⁻¹ H``,
   ``g = Σ Hᵀ R⁻¹ r``, one ``λ`` per landmark (÷10 on success, ×10 on failure). A step
   that would put the point at less than ``min_depth_m`` in front of any camera that
   saw it is rejected (cheirality), so the estimate stays in front of every camera.
3. **Verdict** (:data:`REASONS`): converged, or not converged because it has fewer than
   two sightings, its depth is not determined (short baseline: the standard deviation of
   its depth in the first camera is above :data:`MAX_RELATIVE_DEPTH_SIGMA` of the depth, or
   the information is singular), no point in front of every camera fits, or the iterations
   ran out. A landmark that did not converge keeps the caller's fallback point and
   covariance: never a wild point.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "MAX_ITERATIONS",
    "MAX_RELATIVE_DEPTH_SIGMA",
    "REASONS",
    "REASON_BEHIND_CAMERA",
    "REASON_CONVERGED",
    "REASON_FEW_SIGHTINGS",
    "REASON_NO_CONVERGENCE",
    "REASON_SHORT_BASELINE",
    "Cameras",
    "Sightings",
    "Solution",
    "solve_landmarks",
]

REASON_CONVERGED = 0
REASON_FEW_SIGHTINGS = 1  #: fewer than two sightings: only a ray is known
REASON_SHORT_BASELINE = 2  #: depth not determined (σ_depth / depth too large or singular)
REASON_BEHIND_CAMERA = 3  #: no start point in front of every camera that saw it
REASON_NO_CONVERGENCE = 4  #: Levenberg–Marquardt ran out of iterations
#: Names of the ``REASON_*`` codes, by code.
REASONS: tuple[str, ...] = (
    "converged",
    "few_sightings",
    "short_baseline",
    "behind_camera",
    "no_convergence",
)

#: A landmark whose depth standard deviation (first camera) exceeds this fraction of its
#: depth is "short baseline": its Gaussian covariance would not describe the error.
MAX_RELATIVE_DEPTH_SIGMA = 0.25
#: A landmark with a depth σ above this fraction of its depth at the start point (DLT) is
#: not iterated at all (no baseline).
START_RELATIVE_DEPTH_SIGMA = 2.0
#: Levenberg–Marquardt iterations at most.
MAX_ITERATIONS = 40
#: Converged when the Gauss–Newton decrement ``gᵀ δ`` (the cost the next step would gain,
#: χ² units; the step's length in σ units, squared) is below this.
DECREMENT_TOLERANCE = 1e-10
#: Passes of Levenberg–Marquardt with the pose noise re-evaluated at the previous result.
REWEIGHT_PASSES = 2
#: Sightings per piece of the vectorised evaluation (cache blocking, see :func:`_chunks`).
CHUNK_SIGHTINGS = 16384
_LAMBDA0 = 1e-3
_LAMBDA_MAX = 1e12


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


@dataclass(frozen=True, slots=True, eq=False)
class Solution:
    """Result of :func:`solve_landmarks` for ``M`` landmarks.

    Attributes:
        positions_xyz: ``(M, 3)`` estimates, world, m (the fallback where not converged).
        covariances: ``(M, 3, 3)`` inverse information, m² (the fallback where not
            converged).
        reason: ``(M,)`` int8 ``REASON_*`` code.
        cost: ``(M,)`` ``Σ rᵀ R⁻¹ r`` at the estimate (0 where not converged).
        sightings: ``(M,)`` sightings used.
        last_residual_px: ``(M, 2)`` residual of the last sighting at the estimate, px.
        depth_last: ``(M,)`` depth in the camera of the last sighting, m.
        sigma_depth_last: ``(M,)`` standard deviation of that depth, m.
        iterations: Levenberg–Marquardt iterations run.
    """

    positions_xyz: NDArray[np.float64]
    covariances: NDArray[np.float64]
    reason: NDArray[np.int8]
    cost: NDArray[np.float64]
    sightings: NDArray[np.int64]
    last_residual_px: NDArray[np.float64]
    depth_last: NDArray[np.float64]
    sigma_depth_last: NDArray[np.float64]
    iterations: int

    @property
    def converged(self) -> NDArray[np.bool_]:
        """``(M,)`` ``reason == REASON_CONVERGED``."""
        return self.reason == REASON_CONVERGED


def _inv3(A: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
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
class _Gathered:
    """Per-sighting rows of a problem, sorted by landmark (component rows, ``S`` last).

    ``kr`` ``(9, S)`` ``K Rᵀ`` row-major, ``c`` ``(3, S)`` centres, ``z`` ``(2, S)``,
    ``var`` ``(S,)``, ``cov`` ``(6, 6, S)`` or one ``(6, 6)`` for every sighting or
    ``None``, ``pivot`` ``(3, S)``; ``starts`` ``(M,)`` first row of each landmark;
    ``w`` ``(3, S)`` the entries 00, 01, 11 of ``R⁻¹`` (pixel and pose noise, frozen at a
    point by :func:`_weights`), or ``None``: ``1 / var`` (no pose covariance); ``age``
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
class _Eval:
    """Normal equations of every landmark at one point ``θ = (X, v)``: ``(M,)`` cost,
    ``(M, 5, 5)`` information ``A``, ``(M, 5)`` gradient ``g``, ``(M,)`` closest depth."""

    cost: NDArray[np.float64]
    A: NDArray[np.float64]
    g: NDArray[np.float64]
    min_depth: NDArray[np.float64]


def _select(ok: NDArray[np.bool_], a: _Eval, b: _Eval) -> _Eval:
    """``a`` where ``ok``, else ``b``."""
    return _Eval(
        cost=np.where(ok, a.cost, b.cost),
        A=np.where(ok[:, None, None], a.A, b.A),
        g=np.where(ok[:, None], a.g, b.g),
        min_depth=np.where(ok, a.min_depth, b.min_depth),
    )


def _pose_noise(
    H0: NDArray[np.float64], H1: NDArray[np.float64], a: NDArray[np.float64], s: _Gathered
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``J Σ Jᵀ`` (its 00, 01, 11 entries, ``(S,)`` each) of the pose covariance.

    ``J = [−H, H skew(a)]`` (:func:`~ratkf_cli.estimation.observation.pose_jacobian`), with
    ``H0``, ``H1`` ``(3, S)`` the rows of ``H`` and ``a = X − pivot`` ``(3, S)``.
    """
    J0 = np.concatenate((-H0, np.cross(H0, a, axis=0)), axis=0)  # (6, S)
    J1 = np.concatenate((-H1, np.cross(H1, a, axis=0)), axis=0)
    cov = s.cov if s.cov is not None else np.zeros((6, 6))
    if cov.ndim == 2:  # one covariance for every pose: a BLAS product
        U0, U1 = cov @ J0, cov @ J1
    else:
        U0 = np.einsum("kls,ls->ks", cov, J0)
        U1 = np.einsum("kls,ls->ks", cov, J1)
    return (U0 * J0).sum(axis=0), (U0 * J1).sum(axis=0), (U1 * J1).sum(axis=0)


def _project(theta: NDArray[np.float64], s: _Gathered) -> tuple[NDArray[np.float64], ...]:
    """Per sighting at ``θ`` ``(M, 5)`` (point, drift velocity): ``Xs`` ``(3, S)``, residual
    rows ``r0``, ``r1`` (``z − h(X) − age v``), Jacobian rows ``H0``, ``H1`` ``(3, S)`` and
    the denominator ``D`` ``(S,)``."""
    T = np.ascontiguousarray(theta.T).take(s.landmark, axis=1)  # (5, S)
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
    if s.age is not None:  # the track's drift, age × v
        r0 -= s.age * T[3]
        r1 -= s.age * T[4]
    return Xs, r0, r1, H0, H1, D


def _weights_one(X: NDArray[np.float64], s: _Gathered) -> NDArray[np.float64] | None:
    """``R⁻¹`` entries 00, 01, 11 ``(3, S)`` at ``X`` with the pose noise (``None``: none)."""
    if s.cov is None or s.pivot is None:
        return None
    Xs, _, _, H0, H1, _ = _project(X, s)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        p00, p01, p11 = _pose_noise(H0, H1, Xs - s.pivot, s)
        R00, R01, R11 = s.var + p00, p01, s.var + p11
        det = R00 * R11 - R01 * R01
        return np.stack((R11 / det, -R01 / det, R00 / det))


def _evaluate_one(theta: NDArray[np.float64], s: _Gathered) -> _Eval:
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
    for n, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        A[:, i, j] = A[:, j, i] = sums[n]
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
    return _Eval(cost=cost, A=A, g=g, min_depth=min_depth)


def _solve5(
    A: NDArray[np.float64], g: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``A⁻¹ g`` ``(M, 5)`` and the point block of ``A⁻¹`` ``(M, 3, 3)`` (the marginal
    covariance of the point) by the Schur complement of the velocity block."""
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
        C, _ = _inv3(S)
        gx = g[:, :3] - np.einsum("mij,mj->mi", B, g[:, 3:])
        dx = np.einsum("mij,mj->mi", C, gx)
        dv = np.einsum("mij,mj->mi", Avv_inv, g[:, 3:] - np.einsum("mji,mj->mi", Axv, dx))
    return np.concatenate((dx, dv), axis=1), C


def _dlt_one(s: _Gathered) -> NDArray[np.float64]:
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
    Ninv, _ = _inv3(N)
    with np.errstate(invalid="ignore", over="ignore"):
        Y = np.einsum("mij,mj->mi", Ninv, sums[6:9].T)
    return s.c[:, s.starts].T + Y


def _gather(
    sightings: Sightings, cameras: Cameras, m: int
) -> tuple[_Gathered, NDArray[np.intp], NDArray[np.int64]]:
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
    s = _Gathered(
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


def _subset(s: _Gathered, rows: NDArray[np.intp]) -> tuple[_Gathered, NDArray[np.intp]]:
    """The problem of landmark ``rows`` only (sorted), and their sighting indices."""
    ends = np.append(s.starts[1:], s.landmark.shape[0])
    n = ends[rows] - s.starts[rows]
    new_starts = np.concatenate(([0], np.cumsum(n)[:-1])).astype(np.intp)
    idx = np.repeat(s.starts[rows] - new_starts, n) + np.arange(int(n.sum()))
    cov = s.cov
    sub = _Gathered(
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


def _levenberg_marquardt(
    X: NDArray[np.float64],
    ev: _Eval,
    s: _Gathered,
    done: NDArray[np.bool_],
    min_depth_m: float,
    max_iterations: int,
) -> tuple[NDArray[np.float64], _Eval, NDArray[np.bool_], int]:
    """Iterate every landmark not ``done`` to its minimum (see the module).

    The landmarks still iterating are moved to a smaller problem when they are fewer than
    half of it, so a few slow ones do not cost the whole problem per iteration.
    """
    X, done = X.copy(), done.copy()
    lam = np.full(X.shape[0], _LAMBDA0)
    rows = np.arange(X.shape[0])  # rows of the full problem in the working one
    sub, Xw, evw, dw, lw = s, X, ev, done, lam
    it = 0
    diag = np.arange(5)
    while it < max_iterations and not dw.all():
        if 2 * int(np.count_nonzero(~dw)) < dw.shape[0]:  # shrink the working problem
            X[rows], done[rows] = Xw, dw
            ev = _select(np.isin(np.arange(X.shape[0]), rows), _scatter(evw, rows, ev), ev)
            keep = np.flatnonzero(~dw)
            rows = rows[keep]
            sub, _ = _subset(sub, keep)
            Xw, dw, lw = Xw[keep], dw[keep], lw[keep]
            evw = _Eval(evw.cost[keep], evw.A[keep], evw.g[keep], evw.min_depth[keep])
        it += 1
        Areg = evw.A.copy()
        Areg[:, diag, diag] *= 1.0 + lw[:, None]  # (A + λ diag A) δ = g
        step, _ = _solve5(Areg, evw.g)
        with np.errstate(invalid="ignore", over="ignore"):
            decrement = np.einsum("mi,mi->m", step, evw.g)  # ≈ cost decrease, χ² units
        finite = np.isfinite(step).all(axis=1)
        step[dw | ~finite] = 0.0
        ev_try = _evaluate(Xw + step, sub)
        ok = ~dw & finite & (ev_try.min_depth > min_depth_m) & (ev_try.cost <= evw.cost)
        Xw = np.where(ok[:, None], Xw + step, Xw)
        evw = _select(ok, ev_try, evw)
        lw = np.where(ok, np.maximum(lw / 10.0, 1e-12), lw * 10.0)
        # done: a step worth less than DECREMENT_TOLERANCE in χ² (the point moved a tiny
        # fraction of its σ), or no step improves any more
        dw = dw | (finite & (decrement <= DECREMENT_TOLERANCE)) | (lw > _LAMBDA_MAX)
    X[rows], done[rows] = Xw, dw
    ev = _select(np.isin(np.arange(X.shape[0]), rows), _scatter(evw, rows, ev), ev)
    return X, ev, done, it


def _scatter(part: _Eval, rows: NDArray[np.intp], whole: _Eval) -> _Eval:
    """``whole`` with ``part`` (of ``rows``) written in (copies)."""
    cost, A, g, md = whole.cost.copy(), whole.A.copy(), whole.g.copy(), whole.min_depth.copy()
    cost[rows], A[rows], g[rows], md[rows] = part.cost, part.A, part.g, part.min_depth
    return _Eval(cost, A, g, md)


def _chunks(s: _Gathered) -> list[tuple[slice, _Gathered]]:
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
                _Gathered(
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


def _evaluate(X: NDArray[np.float64], s: _Gathered) -> _Eval:
    """:func:`_evaluate_one`, piece by piece (:func:`_chunks`)."""
    parts = [_evaluate_one(X[sl], sub) for sl, sub in _chunks(s)]
    if len(parts) == 1:
        return parts[0]
    return _Eval(
        cost=np.concatenate([p.cost for p in parts]),
        A=np.concatenate([p.A for p in parts]),
        g=np.concatenate([p.g for p in parts]),
        min_depth=np.concatenate([p.min_depth for p in parts]),
    )


def _weights(X: NDArray[np.float64], s: _Gathered) -> NDArray[np.float64] | None:
    """:func:`_weights_one`, piece by piece (:func:`_chunks`)."""
    if s.cov is None or s.pivot is None:
        return None
    parts = [_weights_one(X[sl], sub) for sl, sub in _chunks(s)]
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)  # type: ignore[arg-type]


def _dlt(s: _Gathered) -> NDArray[np.float64]:
    """:func:`_dlt_one`, piece by piece (:func:`_chunks`)."""
    return np.concatenate([_dlt_one(sub) for _, sub in _chunks(s)])


def _determined(
    X: NDArray[np.float64], C: NDArray[np.float64], s: _Gathered, max_rel: float
) -> NDArray[np.bool_]:
    """``(M,)`` the covariance ``C`` is positive definite and the depth σ in the first
    camera is at most ``max_rel`` times the depth of ``X`` there."""
    f = s.starts
    axis = s.kr[6:9, f].T
    a1 = axis / np.linalg.norm(axis, axis=1)[:, None]
    depth1 = np.einsum("mi,mi->m", a1, X - s.c[:, f].T)
    var1 = np.einsum("mi,mij,mj->m", a1, C, a1)
    finite = np.isfinite(C).all(axis=(1, 2))
    with np.errstate(invalid="ignore"):
        positive = np.linalg.eigvalsh(np.where(finite[:, None, None], C, 0.0)).min(axis=1) > 0
        return finite & positive & (np.sqrt(np.maximum(var1, 0.0)) <= max_rel * depth1)


def solve_landmarks(
    n_landmarks: int,
    sightings: Sightings,
    cameras: Cameras,
    fallback_xyz: NDArray[np.float64],
    fallback_cov: NDArray[np.float64],
    *,
    min_depth_m: float = 1e-3,
    max_relative_depth_sigma: float = MAX_RELATIVE_DEPTH_SIGMA,
    max_iterations: int = MAX_ITERATIONS,
    drift_px: float = 0.0,
) -> Solution:
    """Maximum-likelihood position and covariance of every landmark (see the module).

    Args:
        n_landmarks: ``M``.
        sightings: the sightings (any order; a landmark's first one is its reference).
        cameras: the poses they index.
        fallback_xyz: ``(M, 3)`` start point when the DLT one is unusable, and the result
            where not converged (the undelayed initial point on the first ray), m.
        fallback_cov: ``(M, 3, 3)`` the covariance reported where not converged, m².
        min_depth_m: cheirality margin: the estimate stays this far in front of every
            camera that saw it, m.
        max_relative_depth_sigma: short-baseline threshold on σ_depth / depth.
        max_iterations: Levenberg–Marquardt iterations at most.
        drift_px: tracker drift ``δ``, px per image; with ``sightings.age``, each track has
            a drift velocity ``v`` (px per image, prior ``N(0, δ² I)``) and its sighting
            at age ``k`` sees ``h(X) + k v`` plus white noise ``pixel_var``; the point's
            covariance is marginal over ``v``. 0 (or no ages): white noise only.

    Returns:
        A :class:`Solution`.
    """
    m = int(n_landmarks)
    fb_all = np.asarray(fallback_xyz, dtype=np.float64)
    fcov_all = np.asarray(fallback_cov, dtype=np.float64)
    out_X, out_C = fb_all.copy(), fcov_all.copy()
    s, present, counts = _gather(sightings, cameras, m)
    if drift_px > 0.0 and sightings.age is not None:
        order = np.argsort(np.asarray(sightings.landmark, dtype=np.intp), kind="stable")
        age = np.asarray(sightings.age, dtype=np.float64)[order]
        s = replace(s, age=age, drift_prec=1.0 / float(drift_px) ** 2)
    k = present.shape[0]
    out_reason = np.full(m, REASON_FEW_SIGHTINGS, dtype=np.int8)
    out_cost, out_depth, out_sig = np.zeros(m), np.zeros(m), np.zeros(m)
    out_resid = np.zeros((m, 2))
    if k == 0:
        return Solution(
            out_X, out_C, out_reason, out_cost, counts, out_resid, out_depth, out_sig, 0
        )
    fb = fb_all[present]
    reason = np.full(k, REASON_CONVERGED, dtype=np.int8)
    reason[counts[present] < 2] = REASON_FEW_SIGHTINGS

    # 1. DLT start, or the fallback where it is at infinity or behind a camera
    X = np.zeros((k, 5))  # θ = (point, drift velocity)
    X[:, :3] = _dlt(s)
    fb = np.concatenate((fb, np.zeros((k, 2))), axis=1)
    bad = ~np.isfinite(X).all(axis=1)
    X[bad] = fb[bad]
    s = replace(s, w=_weights(X, s))
    ev = _evaluate(X, s)
    bad |= ~(ev.min_depth > min_depth_m) | ~np.isfinite(ev.cost)
    if bad.any():
        X[bad] = fb[bad]
        ev = _select(bad, _evaluate(X, s), ev)
    start_bad = ~(ev.min_depth > min_depth_m) | ~np.isfinite(ev.cost)
    reason[start_bad & (reason == REASON_CONVERGED)] = REASON_BEHIND_CAMERA
    # hopeless baselines are not iterated (LM would walk along the ray towards infinity)
    vague = ~_determined(X[:, :3], _solve5(ev.A, ev.g)[1], s, START_RELATIVE_DEPTH_SIGMA)
    reason[vague & (reason == REASON_CONVERGED)] = REASON_SHORT_BASELINE

    # 2. Levenberg–Marquardt with the noise frozen at the current point, then the noise
    #    (pose covariance through the Jacobian) re-evaluated at the result: a few passes
    it = 0
    done = reason != REASON_CONVERGED
    for _ in range(REWEIGHT_PASSES if s.cov is not None else 1):
        s = replace(s, w=_weights(X, s))
        ev = _select(done, ev, _evaluate(X, s))
        X, ev, done_now, n_it = _levenberg_marquardt(X, ev, s, done, min_depth_m, max_iterations)
        it += n_it
    done = done_now
    if s.cov is not None:  # the information at the estimate, with the noise at it
        s = replace(s, w=_weights(X, s))
        ev = _evaluate(X, s)
    # 3. covariance = inverse information, and the verdict
    C = _solve5(ev.A, ev.g)[1]  # the point's covariance, marginal over the drift
    C = 0.5 * (C + C.transpose(0, 2, 1))
    X = X[:, :3]
    fb = fb[:, :3]
    determined = _determined(X, C, s, max_relative_depth_sigma)
    reason[~determined & (reason == REASON_CONVERGED)] = REASON_SHORT_BASELINE
    reason[~done & (reason == REASON_CONVERGED)] = REASON_NO_CONVERGENCE
    conv = reason == REASON_CONVERGED
    X = np.where(conv[:, None], X, fb)
    C = np.where(conv[:, None, None], C, fcov_all[present])

    # diagnostics at the last sighting
    last = np.append(s.starts[1:], s.landmark.shape[0]) - 1
    KR_l = s.kr[:, last].T.reshape(-1, 3, 3)
    d_l = X - s.c[:, last].T
    ND = np.einsum("mij,mj->mi", KR_l, d_l)
    with np.errstate(divide="ignore", invalid="ignore"):
        resid = s.z[:, last].T - ND[:, :2] / ND[:, 2:3]
    a_l = KR_l[:, 2] / np.linalg.norm(KR_l[:, 2], axis=1, keepdims=True)
    out_X[present], out_C[present], out_reason[present] = X, C, reason
    out_cost[present] = np.where(conv, ev.cost, 0.0)
    out_resid[present] = np.nan_to_num(resid)
    out_depth[present] = np.einsum("mi,mi->m", a_l, d_l)
    out_sig[present] = np.sqrt(np.maximum(np.einsum("mi,mij,mj->m", a_l, C, a_l), 0.0))
    return Solution(
        positions_xyz=out_X,
        covariances=out_C,
        reason=out_reason,
        cost=out_cost,
        sightings=counts,
        last_residual_px=out_resid,
        depth_last=out_depth,
        sigma_depth_last=out_sig,
        iterations=it,
    )
