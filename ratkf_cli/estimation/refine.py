"""``--method refined``: the offline optimum with outlier rejection (issue 25).

The same multi-view least-squares solve as ``batch``
(:func:`~ratkf_cli.estimation.offline.solve_landmarks`; one pass to a looser step,
:data:`REWEIGHT_PASSES`, :data:`DECREMENT_TOLERANCE`), then the two checks COLMAP's
point triangulator makes on a point with known poses, with its default thresholds:

1. **Reprojection error.** A sighting whose reprojection error at the estimate is above
   :data:`MAX_REPROJECTION_PX` (px, ideal pinhole image of ``K``) is an outlier: a tracker
   that jumped to another corner, a drifted window. The outliers are dropped and the
   landmark is solved again from the rest (at most :data:`REJECTION_PASSES` rounds); a
   landmark left with fewer than two sightings is not solved (``few_sightings``).
2. **Triangulation angle.** A landmark whose largest angle between the rays of two of its
   sightings at the estimate is below :data:`MIN_TRIANGULATION_DEG` is not determined by
   its sightings (its depth is a guess along the ray) and is not solved (``low_angle``).
   The angle is taken between each ray and the first and the last ray of the track (the
   pair that spans the track), so it is at most the largest pairwise angle and never above.
3. **Precision.** A landmark whose depth standard deviation along the ray of its first
   sighting is above :data:`MAX_RELATIVE_DEPTH_SIGMA` of that depth is not in the map
   (``short_baseline``): 1/16 (6.25 %, a 2σ depth interval within ±12.5 %), taken in the
   honest covariance the map reports (:class:`RefinedBank`: the solve's covariance with
   the tracker drift as a consider parameter and scaled by the residual variance factor,
   :mod:`~ratkf_cli.estimation.tails`), never smaller than the solve's own. It is looser
   than the output's 2 % "converged" ellipsoid line because that covariance is wider (at
   2 % it keeps 2,521 of the corridor's points where the solve's own kept 4,461). The level
   is the one that keeps at least half of COLMAP's points at a median error at most
   1.5× COLMAP's on both benchmark logs (``benchmarks/README.md``, issue 25); on those
   logs the depth σ ranks the landmarks by their true error better than the
   triangulation angle, the track length or the residuals do.

A landmark that fails either check keeps its undelayed initial state with ``updates = 0``
(as a ``batch`` solve that did not converge), so the final map of ``refined`` holds the
refined points where ``updates > 0``. ``refined`` is an added map beside the filters',
which are unchanged.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.bank import LandmarkFilterBank
from ratkf_cli.estimation.offline import (
    REASON_CONVERGED,
    REASON_FEW_SIGHTINGS,
    REASON_SHORT_BASELINE,
    Cameras,
    Sightings,
    Solution,
    solve_landmarks,
)
from ratkf_cli.estimation.offline_bank import OfflineBank
from ratkf_cli.estimation.records import LandmarkTable

__all__ = [
    "MAX_RELATIVE_DEPTH_SIGMA",
    "MAX_REPROJECTION_PX",
    "MIN_TRIANGULATION_DEG",
    "REASON_LOW_ANGLE",
    "RefinedBank",
    "refine_landmarks",
    "relative_depth_sigma",
    "reprojection_px",
    "triangulation_angle_deg",
]

#: Largest reprojection error (px) of a sighting kept (COLMAP's ``filter_max_reproj_error``).
MAX_REPROJECTION_PX = 4.0
#: Smallest triangulation angle (degrees) of a landmark kept (COLMAP's ``min_angle``).
MIN_TRIANGULATION_DEG = 1.5
#: Largest depth σ / depth (first sighting's ray) of a landmark kept, in the reported
#: (honest) covariance: 1/16, a 2σ interval within ±12.5 % of the depth (see the module).
MAX_RELATIVE_DEPTH_SIGMA = 0.0625
#: Rounds of drop-the-outliers-and-solve-again at most.
REJECTION_PASSES = 4
#: Reason code of a landmark rejected for its triangulation angle (after ``offline``'s).
REASON_LOW_ANGLE = 5
#: Convergence of the refinement's solves: a landmark is done when the next step would
#: lower its cost by less than this (χ²): the point within 1/1000 of its σ of the optimum,
#: far below its error (``batch`` iterates to 1e-10: a third more iterations).
DECREMENT_TOLERANCE = 1e-6
#: Levenberg–Marquardt passes of the refinement's solves: one, with the pose noise at the
#: DLT start (``batch`` re-evaluates it at the first pass's result and iterates again: the
#: points move by a median 1e-4 σ, 2 % of σ at the 99th percentile, on the corridor).
REWEIGHT_PASSES = 1
#: Growth of a tracked landmark's sightings since its last solve that makes an
#: intermediate table solve it again (:class:`RefinedBank`).
INTERMEDIATE_GROWTH = 2.0


def reprojection_px(
    X: NDArray[np.float64], sightings: Sightings, cameras: Cameras
) -> NDArray[np.float64]:
    """``(S,)`` reprojection error (px) of every sighting at its landmark's ``(M, 3)`` point
    ``X`` (world, m); inf for a point at or behind the camera."""
    lm, cam = np.asarray(sightings.landmark), np.asarray(sightings.camera)
    nd = np.einsum("sij,sj->si", cameras.KR[cam], X[lm] - cameras.center_w[cam])
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm(sightings.z_px - nd[:, :2] / nd[:, 2:3], axis=1)
    return np.where((nd[:, 2] > 0) & np.isfinite(err), err, np.inf)


def triangulation_angle_deg(
    X: NDArray[np.float64], sightings: Sightings, cameras: Cameras
) -> NDArray[np.float64]:
    """``(M,)`` largest angle (degrees) at the ``(M, 3)`` points ``X`` between the ray of a
    sighting and the ray of the first or the last sighting of the same landmark (in the
    sightings' order); 0 for a landmark with one sighting."""
    m = X.shape[0]
    lm = np.asarray(sightings.landmark, dtype=np.intp)
    rays = X[lm] - cameras.center_w[np.asarray(sightings.camera)]
    rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-300)
    idx = np.arange(lm.shape[0])
    first = np.full(m, lm.shape[0], dtype=np.intp)
    np.minimum.at(first, lm, idx)
    last = np.full(m, -1, dtype=np.intp)
    np.maximum.at(last, lm, idx)
    out = np.zeros(m)
    if lm.shape[0] == 0:
        return out
    for ref in (first, last):
        cos = np.einsum("si,si->s", rays, rays[ref[lm]])
        ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        np.maximum.at(out, lm, ang)
    return out


def relative_depth_sigma(
    X: NDArray[np.float64], C: NDArray[np.float64], sightings: Sightings, cameras: Cameras
) -> NDArray[np.float64]:
    """``(M,)`` standard deviation of the ``(M, 3)`` points ``X`` (covariances ``C``,
    ``(M, 3, 3)``) along the ray of each landmark's first sighting, over the distance from
    that camera; inf for a landmark without sightings or a non-finite covariance."""
    m = X.shape[0]
    lm = np.asarray(sightings.landmark, dtype=np.intp)
    idx = np.full(m, lm.shape[0], dtype=np.intp)
    np.minimum.at(idx, lm, np.arange(lm.shape[0]))  # each landmark's first sighting
    out = np.full(m, np.inf)
    has = idx < lm.shape[0]
    ray = X[has] - cameras.center_w[np.asarray(sightings.camera, dtype=np.intp)[idx[has]]]
    dist = np.linalg.norm(ray, axis=1)
    a = ray / np.maximum(dist, 1e-300)[:, None]
    with np.errstate(invalid="ignore"):
        var = np.einsum("mi,mij,mj->m", a, C[has], a)
        rel = np.sqrt(np.maximum(var, 0.0)) / dist
    out[has] = np.where(np.isfinite(rel), rel, np.inf)
    return out


def _worst_outliers(
    err: NDArray[np.float64], landmark: NDArray[np.intp], m: int, max_px: float
) -> NDArray[np.bool_]:
    """``(S,)`` the worst sighting of each landmark, where it is above ``max_px``."""
    worst = np.full(m, -np.inf)
    np.maximum.at(worst, landmark, np.where(np.isfinite(err), err, 1e300))
    e = np.where(np.isfinite(err), err, 1e300)
    first = np.full(m, landmark.shape[0], dtype=np.intp)
    hit = np.flatnonzero((e == worst[landmark]) & (e > max_px))
    np.minimum.at(first, landmark[hit], hit)  # one sighting per landmark, if tied
    out = np.zeros(landmark.shape[0], dtype=bool)
    out[first[first < landmark.shape[0]]] = True
    return out


def _out_of_map(
    X: NDArray[np.float64],
    C: NDArray[np.float64],
    s: Sightings,
    cameras: Cameras,
    min_triangulation_deg: float,
    max_relative_depth_sigma: float,
) -> NDArray[np.bool_]:
    """``(M,)`` landmarks the angle or the precision check rejects at ``X``, ``C``."""
    low = triangulation_angle_deg(X, s, cameras) < min_triangulation_deg
    return low | (relative_depth_sigma(X, C, s, cameras) > max_relative_depth_sigma)


def _resolve(
    rows: NDArray[np.intp],
    s: Sightings,
    cameras: Cameras,
    fallback_xyz: NDArray[np.float64],
    fallback_cov: NDArray[np.float64],
    min_depth_m: float,
) -> Solution:
    """Solve the landmarks ``rows`` (sorted) alone from their sightings in ``s``."""
    sel = np.flatnonzero(np.isin(s.landmark, rows))
    sub = Sightings(
        landmark=np.searchsorted(rows, s.landmark[sel]),
        camera=s.camera[sel],
        z_px=s.z_px[sel],
        pixel_var=s.pixel_var[sel],
        age=None if s.age is None else s.age[sel],
    )
    return solve_landmarks(
        rows.shape[0], sub, cameras, fallback_xyz[rows], fallback_cov[rows],
        min_depth_m=min_depth_m, decrement_tolerance=DECREMENT_TOLERANCE,
        reweight_passes=REWEIGHT_PASSES,
    )  # fmt: skip


def refine_landmarks(
    n_landmarks: int,
    sightings: Sightings,
    cameras: Cameras,
    fallback_xyz: NDArray[np.float64],
    fallback_cov: NDArray[np.float64],
    *,
    max_reprojection_px: float = MAX_REPROJECTION_PX,
    min_triangulation_deg: float = MIN_TRIANGULATION_DEG,
    max_relative_depth_sigma: float = MAX_RELATIVE_DEPTH_SIGMA,
    min_depth_m: float = 1e-3,
) -> Solution:
    """:func:`~ratkf_cli.estimation.offline.solve_landmarks` with outlier rejection by
    reprojection error and triangulation angle (see the module); arguments as there.

    Returns:
        A :class:`~ratkf_cli.estimation.offline.Solution`; ``sightings`` counts the inliers
        used, ``reason`` is :data:`REASON_LOW_ANGLE` for a landmark rejected by its angle.
    """
    m = int(n_landmarks)
    s = sightings
    fb, fcov = np.asarray(fallback_xyz, np.float64), np.asarray(fallback_cov, np.float64)
    sol = solve_landmarks(
        m, s, cameras, fb, fcov, min_depth_m=min_depth_m,
        decrement_tolerance=DECREMENT_TOLERANCE, reweight_passes=REWEIGHT_PASSES,
    )  # fmt: skip
    X, C, reason = sol.positions_xyz.copy(), sol.covariances.copy(), sol.reason.copy()
    cost, used = sol.cost.copy(), sol.sightings.copy()
    active = np.ones(m, dtype=bool)  # landmarks whose sightings may hold an outlier
    for _ in range(REJECTION_PASSES):
        # only the landmarks solved again in the last round can have one now (the others
        # had none and did not change)
        sel = np.flatnonzero(active[s.landmark])
        a = Sightings(s.landmark[sel], s.camera[sel], s.z_px[sel], s.pixel_var[sel])
        worst = _worst_outliers(reprojection_px(X, a, cameras), a.landmark, m,
                                max_reprojection_px)  # fmt: skip
        worst &= reason[a.landmark] == REASON_CONVERGED
        # a landmark already out of the map is not solved again: dropping a sighting does
        # not widen its triangulation angle nor shrink its depth sigma
        out = _out_of_map(X, C, a, cameras, min_triangulation_deg, max_relative_depth_sigma)
        worst &= ~out[a.landmark]
        if not worst.any():
            break
        drop = np.zeros(s.landmark.shape[0], dtype=bool)
        drop[sel[worst]] = True
        keep = ~drop
        s = Sightings(s.landmark[keep], s.camera[keep], s.z_px[keep], s.pixel_var[keep],
                      None if s.age is None else s.age[keep])  # fmt: skip
        rows = np.flatnonzero(np.bincount(np.asarray(s.landmark), minlength=m) < used)
        active[:] = False
        active[rows] = True
        part = _resolve(rows, s, cameras, fb, fcov, min_depth_m)
        X[rows], C[rows], reason[rows] = part.positions_xyz, part.covariances, part.reason
        cost[rows], used[rows] = part.cost, part.sightings
    angle = triangulation_angle_deg(X, s, cameras)
    reason[(reason == REASON_CONVERGED) & (angle < min_triangulation_deg)] = REASON_LOW_ANGLE
    reason[(used < 2) & (reason == REASON_CONVERGED)] = REASON_FEW_SIGHTINGS
    vague = relative_depth_sigma(X, C, s, cameras) > max_relative_depth_sigma
    reason[vague & (reason == REASON_CONVERGED)] = REASON_SHORT_BASELINE
    bad = reason != REASON_CONVERGED
    return Solution(
        positions_xyz=np.where(bad[:, None], fb, X),
        covariances=np.where(bad[:, None, None], fcov, C),
        reason=reason,
        cost=np.where(bad, 0.0, cost),
        sightings=used,
        last_residual_px=sol.last_residual_px,
        depth_last=sol.depth_last,
        sigma_depth_last=sol.sigma_depth_last,
        iterations=sol.iterations,
    )


class RefinedBank(OfflineBank):
    """``batch`` with outlier rejection: the refined final map (see the module).

    A retired track and the final map (:meth:`final_table`) are solved from all their
    sightings. An intermediate table of every landmark (the ellipsoids, the display clouds,
    ``--map-every``: several times a second) re-solves a tracked landmark only once its
    sightings have grown by :data:`INTERMEDIATE_GROWTH` since its last solve, so a track
    is solved a logarithmic number of times while it lasts, not at every table, and with
    ``batch``'s plain solve (no rejection passes): a live track's view until it is
    retired and refined.
    """

    METHODS = ("refined",)
    #: The map's precision line is drawn in the consider / residual covariance, and the
    #: map reports that one: no tracker misfit factor (with it in the line, the corridor's
    #: map at 4,000 features keeps 4,992 points at 1.07 %, not 5,305 at 1.12 %).
    USES_MISFIT = False
    #: The precision line was measured with the white-noise residual factor (issue 25).
    DRIFT_AWARE_LAMBDA = False

    def _allocate(self, capacity: int) -> None:
        n = self._n
        old = getattr(self, "_solved_at", None)
        old_plain = getattr(self, "_plain", None)
        super()._allocate(capacity)
        solved_at = np.zeros(capacity, dtype=np.uint32)
        plain = np.zeros(capacity, dtype=bool)
        if old is not None and old_plain is not None:
            solved_at[:n] = old[:n]
            plain[:n] = old_plain[:n]
        self._solved_at = solved_at
        self._plain = plain

    def _compact_rows(self, kept: NDArray[np.intp]) -> None:
        self._solved_at[: kept.shape[0]] = self._solved_at.take(kept)
        self._plain[: kept.shape[0]] = self._plain.take(kept)
        super()._compact_rows(kept)

    def _solve(self, rows: NDArray[np.intp]) -> tuple[NDArray[np.intp], Solution]:
        solved, sol = super()._solve(rows)
        self._solved_at[solved] = self._sightings.take(solved)
        self._plain[solved] = self._intermediate
        return solved, sol

    def _tail_covariances(
        self, sol: Solution, sel: NDArray[np.intp], rows: NDArray[np.intp]
    ) -> Solution:
        """The honest covariances of :meth:`OfflineBank._tail_covariances`, then the
        precision check of the module in them: a refined landmark whose honest depth σ is
        above :data:`MAX_RELATIVE_DEPTH_SIGMA` keeps its initial state (``short_baseline``).
        A live track's intermediate view is not checked (as it is not refined)."""
        sol = super()._tail_covariances(sol, sel, rows)
        if self._intermediate:
            return sol
        c = self._n_cam
        rel = relative_depth_sigma(
            sol.positions_xyz,
            sol.covariances,
            Sightings(
                landmark=np.searchsorted(rows, self._obs_row[sel]),
                camera=self._obs_cam[sel],
                z_px=self._obs_z[sel],
                pixel_var=np.ones(sel.shape[0]),
            ),
            Cameras(self._cam_KR[:c], self._cam_t[:c], None, self._cam_pivot[:c]),
        )
        vague = sol.converged & (rel > MAX_RELATIVE_DEPTH_SIGMA)
        if not vague.any():
            return sol
        return replace(
            sol,
            positions_xyz=np.where(vague[:, None], self._x0[rows], sol.positions_xyz),
            covariances=np.where(vague[:, None, None], self._P0[rows], sol.covariances),
            reason=np.where(vague, REASON_SHORT_BASELINE, sol.reason),
            cost=np.where(vague, 0.0, sol.cost),
        )

    def table(self, ids: NDArray[np.uint64] | None = None) -> LandmarkTable:
        """As :meth:`OfflineBank.table` for ``ids``; for every landmark (``None``) an
        intermediate table (see the class)."""
        if ids is not None:
            return super().table(ids)
        rows = self._sorted_rows
        grown = np.ceil(INTERMEDIATE_GROWTH * self._solved_at.take(rows))
        self._intermediate = True
        try:
            self._solve_dirty(rows[self._sightings.take(rows) >= np.maximum(grown, 2)])
        finally:
            self._intermediate = False
        return LandmarkFilterBank.table(self)

    def final_table(self) -> LandmarkTable:
        """Every landmark, each tracked one solved from all its sightings so far, with
        the rejection and the checks (a live track whose latest solve was an intermediate
        view's plain solve is solved again)."""
        rows = self._sorted_rows
        self._dirty[rows[self._plain.take(rows)]] = True
        return super().table()

    _intermediate = False

    # an instance method where OfflineBank has a static one: it is only called on self
    def _solver(  # type: ignore[override]
        self,
        n: int,
        sightings: Sightings,
        cameras: Cameras,
        fallback_xyz: NDArray[np.float64],
        fallback_cov: NDArray[np.float64],
        min_depth_m: float,
    ) -> Solution:
        if self._intermediate:  # a view of a live track: the plain solve, one pass
            return solve_landmarks(
                n, sightings, cameras, fallback_xyz, fallback_cov, min_depth_m=min_depth_m,
                decrement_tolerance=DECREMENT_TOLERANCE, reweight_passes=REWEIGHT_PASSES,
            )  # fmt: skip
        return refine_landmarks(
            n, sightings, cameras, fallback_xyz, fallback_cov, min_depth_m=min_depth_m
        )
