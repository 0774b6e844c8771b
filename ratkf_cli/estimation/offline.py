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

from ratkf_cli.estimation.offline_kernels import (
    Cameras,
    Evaluation,
    Gathered,
    Sightings,
    dlt,
    evaluate,
    gather,
    scatter,
    select,
    solve5,
    subset,
    weights,
)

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
_LAMBDA0 = 1e-3
_LAMBDA_MAX = 1e12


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
        converged: NDArray[np.bool_] = self.reason == REASON_CONVERGED
        return converged


def _levenberg_marquardt(
    X: NDArray[np.float64],
    ev: Evaluation,
    s: Gathered,
    done: NDArray[np.bool_],
    min_depth_m: float,
    max_iterations: int,
    tolerance: float = DECREMENT_TOLERANCE,
) -> tuple[NDArray[np.float64], Evaluation, NDArray[np.bool_], int]:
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
            ev = select(np.isin(np.arange(X.shape[0]), rows), scatter(evw, rows, ev), ev)
            keep = np.flatnonzero(~dw)
            rows = rows[keep]
            sub, _ = subset(sub, keep)
            Xw, dw, lw = Xw[keep], dw[keep], lw[keep]
            evw = Evaluation(evw.cost[keep], evw.A[keep], evw.g[keep], evw.min_depth[keep])
        it += 1
        Areg = evw.A.copy()
        Areg[:, diag, diag] *= 1.0 + lw[:, None]  # (A + λ diag A) δ = g
        step, _ = solve5(Areg, evw.g, s.age is not None)
        with np.errstate(invalid="ignore", over="ignore"):
            decrement = np.einsum("mi,mi->m", step, evw.g)  # ≈ cost decrease, χ² units
        finite = np.isfinite(step).all(axis=1)
        step[dw | ~finite] = 0.0
        ev_try = evaluate(Xw + step, sub)
        ok = ~dw & finite & (ev_try.min_depth > min_depth_m) & (ev_try.cost <= evw.cost)
        Xw = np.where(ok[:, None], Xw + step, Xw)
        evw = select(ok, ev_try, evw)
        lw = np.where(ok, np.maximum(lw / 10.0, 1e-12), lw * 10.0)
        # done: a step worth less than ``tolerance`` in χ² (the point moved a tiny
        # fraction of its σ), or no step improves any more
        dw = dw | (finite & (decrement <= tolerance)) | (lw > _LAMBDA_MAX)
    X[rows], done[rows] = Xw, dw
    ev = select(np.isin(np.arange(X.shape[0]), rows), scatter(evw, rows, ev), ev)
    return X, ev, done, it


def _determined(
    X: NDArray[np.float64], C: NDArray[np.float64], s: Gathered, max_rel: float
) -> NDArray[np.bool_]:
    """``(M,)`` the covariance ``C`` is positive definite and the depth σ in the first
    camera is at most ``max_rel`` times the depth of ``X`` there."""
    f = s.starts
    axis = s.kr[6:9, f].T
    a1 = axis / np.linalg.norm(axis, axis=1)[:, None]
    depth1 = np.einsum("mi,mi->m", a1, X - s.c[:, f].T)
    var1 = np.einsum("mi,mij,mj->m", a1, C, a1)
    finite: NDArray[np.bool_] = np.isfinite(C).all(axis=(1, 2))  # type: ignore[assignment]
    with np.errstate(invalid="ignore"):
        positive = np.linalg.eigvalsh(np.where(finite[:, None, None], C, 0.0)).min(axis=1) > 0
        ok: NDArray[np.bool_] = (
            finite & positive & (np.sqrt(np.maximum(var1, 0.0)) <= max_rel * depth1)
        )
        return ok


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
    decrement_tolerance: float = DECREMENT_TOLERANCE,
    reweight_passes: int = REWEIGHT_PASSES,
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
        decrement_tolerance: a landmark has converged when the next step would lower its
            cost by less than this (χ²; the step is about its square root in σ units).
        reweight_passes: Levenberg–Marquardt passes, the pose noise re-evaluated at the
            previous pass's result before each (at least 1).

    Returns:
        A :class:`Solution`.
    """
    # Long: the Gauss-Newton loop and its reason bookkeeping share the per-landmark arrays
    m = int(n_landmarks)
    fb_all = np.asarray(fallback_xyz, dtype=np.float64)
    fcov_all = np.asarray(fallback_cov, dtype=np.float64)
    out_X, out_C = fb_all.copy(), fcov_all.copy()
    s, present, counts = gather(sightings, cameras, m)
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
    X[:, :3] = dlt(s)
    fb = np.concatenate((fb, np.zeros((k, 2))), axis=1)
    bad = ~np.isfinite(X).all(axis=1)
    X[bad] = fb[bad]
    s = replace(s, w=weights(X, s))
    ev = evaluate(X, s)
    bad |= ~(ev.min_depth > min_depth_m) | ~np.isfinite(ev.cost)
    if bad.any():
        X[bad] = fb[bad]
        ev = select(bad, evaluate(X, s), ev)
    weighted_at_x = not bad.any()  # the weights of ``s`` are the ones at ``X``
    start_bad = ~(ev.min_depth > min_depth_m) | ~np.isfinite(ev.cost)
    reason[start_bad & (reason == REASON_CONVERGED)] = REASON_BEHIND_CAMERA
    # hopeless baselines are not iterated (LM would walk along the ray towards infinity)
    drift = s.age is not None
    vague = ~_determined(X[:, :3], solve5(ev.A, ev.g, drift)[1], s, START_RELATIVE_DEPTH_SIGMA)
    reason[vague & (reason == REASON_CONVERGED)] = REASON_SHORT_BASELINE

    # 2. Levenberg–Marquardt with the noise frozen at the current point, then the noise
    #    (pose covariance through the Jacobian) re-evaluated at the result: a few passes
    it = 0
    done = reason != REASON_CONVERGED
    for n_pass in range(max(int(reweight_passes), 1) if s.cov is not None else 1):
        if n_pass or not weighted_at_x:  # (else ``ev`` is already the evaluation at X)
            s = replace(s, w=weights(X, s))
            ev = select(done, ev, evaluate(X, s))
        X, ev, done_now, n_it = _levenberg_marquardt(
            X, ev, s, done, min_depth_m, max_iterations, decrement_tolerance
        )
        it += n_it
    done = done_now
    if s.cov is not None:  # the information at the estimate, with the noise at it
        s = replace(s, w=weights(X, s))
        ev = evaluate(X, s)
    # 3. covariance = inverse information, and the verdict
    C = solve5(ev.A, ev.g, drift)[1]  # the point's covariance, marginal over the drift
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
