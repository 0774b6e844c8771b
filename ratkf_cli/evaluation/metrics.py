"""Landmark accuracy and consistency metrics (numpy only, vectorised over landmarks).

Definitions (``formats/README.md`` ``ratkf eval`` section documents the JSON keys):

- error ``e = |X̂ − X|`` (m), with ``X̂`` the final estimate and ``X`` the true point;
  relative error ``e / z`` with ``z`` the true depth along the first camera's optical axis.
- eligible: at least ``min_sightings`` sightings; scored: eligible with a true point.
- gross error: relative error above :data:`GROSS_ERROR_THRESHOLD` (25 %).
- NEES ``dᵀ P⁻¹ d`` (``d = X̂ − X``, ``P`` the 3×3 covariance); integrity: the fraction of scored
  landmarks with NEES ≤ ``chi2.ppf(0.997, 3)`` (13.93), which a consistent filter meets 99.7 %
  of the time; ANEES: mean NEES (3 for a consistent filter).
- NEES rise: the ANEES of the scored landmarks first seen in the last quarter of the log
  over that of those first seen in the first quarter (quarters by the quantiles 0.25 and
  0.75 of their first-sighting stamps; 1 when consistency does not change over the log).
- diverged: ``STATUS_DIVERGED`` landmarks; behind camera: final estimate at or behind the first
  camera (depth ≤ 0 in the run's camera at the first stamp); both over all landmarks.
- correction rate: applied updates with r < 1 over applied updates; mean r over applied updates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from ratkf_cli.estimation.records import STATUS_DIVERGED, LandmarkTable
from ratkf_cli.evaluation.output_log import CameraTrack, UpdateLog
from ratkf_cli.evaluation.truth import REASONS, TruthPoints

__all__ = [
    "GROSS_ERROR_THRESHOLD",
    "INTEGRITY_PROBABILITY",
    "LandmarkScores",
    "MethodMetrics",
    "first_camera_depth",
    "nees",
    "nees_threshold",
    "quarter_anees",
    "score_landmarks",
    "summarise",
]

#: Relative error above which an estimate is a gross error.
GROSS_ERROR_THRESHOLD = 0.25
#: Probability of the NEES integrity bound (χ²₃ quantile).
INTEGRITY_PROBABILITY = 0.997


def nees_threshold(probability: float = INTEGRITY_PROBABILITY) -> float:
    """``chi2.ppf(probability, 3)``: the NEES a consistent 3-D estimate stays under."""
    return float(chi2.ppf(probability, 3))


def nees(err: NDArray[np.float64], cov: NDArray[np.float64]) -> NDArray[np.float64]:
    """NEES ``dᵀ P⁻¹ d`` of ``(N, 3)`` errors with ``(N, 3, 3)`` covariances (m, m²).

    Computed by eigen-decomposition (``P`` symmetrised), so a singular or indefinite ``P``
    gives ``inf`` instead of an error.
    """
    if err.shape[0] == 0:
        return np.zeros(0)
    sym = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        lam, vec = np.linalg.eigh(np.nan_to_num(sym, nan=0.0, posinf=0.0, neginf=0.0))
        proj = np.einsum("nij,ni->nj", vec, err)
        tol = 1e-300
        terms = np.where(lam > tol, proj**2 / np.where(lam > tol, lam, 1.0), np.inf)
        terms = np.where((lam <= tol) & (proj == 0), 0.0, terms)
        out = terms.sum(axis=1)
    out[~np.isfinite(cov).all(axis=(1, 2)) | ~np.isfinite(err).all(axis=1)] = np.inf
    return out


def first_camera_depth(
    points_w: NDArray[np.float64], first_stamp_ns: NDArray[np.int64], track: CameraTrack
) -> NDArray[np.float64]:
    """Depth (m) of ``(N, 3)`` world points along the run camera's optical axis at each first
    stamp; NaN where the stamp has no camera pose."""
    rows, exact = track.indices(first_stamp_ns)
    if points_w.shape[0] == 0:
        return np.zeros(0)
    z = track.poses(rows).inverse().apply(points_w).reshape(-1, 3)[:, 2]
    return np.where(exact, z, np.nan)


@dataclass(frozen=True, slots=True, eq=False)
class LandmarkScores:
    """Per-landmark scores of one map (arrays over the map's ``N`` landmarks).

    Attributes:
        ids: ``(N,)`` uint64.
        eligible: ``(N,)`` at least ``min_sightings`` sightings.
        scored: ``(N,)`` eligible and with a true point.
        reason: ``(N,)`` int8 truth reason (index into :data:`REASONS`; -1 = id not in truth).
        true_w: ``(N, 3)`` true points, m (NaN without truth).
        error_m: ``(N,)`` ``|X̂ − X|``, m (NaN without truth).
        rel_error: ``(N,)`` error over true first-camera depth (NaN without truth).
        nees: ``(N,)`` NEES (NaN without truth; inf for a singular covariance).
        depth_first: ``(N,)`` depth of the estimate in the first camera (run pose), m.
    """

    ids: NDArray[np.uint64]
    eligible: NDArray[np.bool_]
    scored: NDArray[np.bool_]
    reason: NDArray[np.int8]
    true_w: NDArray[np.float64]
    error_m: NDArray[np.float64]
    rel_error: NDArray[np.float64]
    nees: NDArray[np.float64]
    depth_first: NDArray[np.float64]


def score_landmarks(
    table: LandmarkTable, truth: TruthPoints, track: CameraTrack, min_sightings: int
) -> LandmarkScores:
    """Score every landmark of a map against the truth (vectorised)."""
    n = table.ids.size
    idx = np.clip(np.searchsorted(truth.ids, table.ids), 0, max(truth.ids.size - 1, 0))
    found = truth.ids[idx] == table.ids if truth.ids.size else np.zeros(n, dtype=bool)
    reason = np.where(found, truth.reason[idx] if truth.ids.size else -1, -1).astype(np.int8)
    has = reason == 0
    true_w = np.where(has[:, None], truth.points_w[idx] if truth.ids.size else np.nan, np.nan)
    z_true = np.where(has, truth.depth_m[idx] if truth.ids.size else np.nan, np.nan)
    d = table.positions_xyz - true_w
    err = np.linalg.norm(d, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = err / z_true
    ne = np.where(has, nees(np.nan_to_num(d), table.covariances), np.nan)
    eligible = table.sightings >= min_sightings
    return LandmarkScores(
        ids=table.ids,
        eligible=eligible,
        scored=eligible & has,
        reason=reason,
        true_w=true_w,
        error_m=err,
        rel_error=rel,
        nees=ne,
        depth_first=first_camera_depth(table.positions_xyz, table.first_stamp_ns, track),
    )


@dataclass(frozen=True, slots=True)
class MethodMetrics:
    """The figures of one method (``None`` where nothing was scored).

    Attributes:
        method: method name.
        landmarks: landmarks in the final map.
        eligible: landmarks with at least ``min_sightings`` sightings.
        scored: eligible landmarks with a true point.
        no_truth: eligible landmarks without one, per reason.
        median_error_m, p90_error_m: error quantiles, m.
        median_rel_error, p90_rel_error: relative error quantiles (fraction of depth).
        gross_errors: scored landmarks with relative error > the threshold; ``gross_error_rate``
            their fraction.
        diverged: ``STATUS_DIVERGED`` landmarks of the final map (all, not only scored).
        behind_camera: final estimates at or behind the first camera (all landmarks).
        integrity: fraction of scored landmarks with NEES ≤ the χ²₃ bound.
        anees: mean NEES of the scored landmarks; median_nees their median.
        anees_first_quarter, anees_last_quarter: the ANEES of the scored landmarks first
            seen in the first / last quarter of their first-sighting stamps;
            nees_rise the second over the first.
        updates: applied updates (r > 0); corrected: those with r < 1.
        correction_rate: corrected / updates; mean_r: mean applied r.
    """

    method: str
    landmarks: int
    eligible: int
    scored: int
    no_truth: dict[str, int] = field(default_factory=dict)
    median_error_m: float | None = None
    p90_error_m: float | None = None
    median_rel_error: float | None = None
    p90_rel_error: float | None = None
    gross_errors: int = 0
    gross_error_rate: float | None = None
    diverged: int = 0
    behind_camera: int = 0
    integrity: float | None = None
    anees: float | None = None
    median_nees: float | None = None
    anees_first_quarter: float | None = None
    anees_last_quarter: float | None = None
    nees_rise: float | None = None
    updates: int = 0
    corrected: int = 0
    correction_rate: float | None = None
    mean_r: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, stable keys (non-finite floats become ``None``)."""
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if isinstance(v, float) and not np.isfinite(v):
                v = None
            out[name] = v
        return out


def _q(x: NDArray[np.float64], q: float) -> float | None:
    return float(np.quantile(x, q)) if x.size else None


def quarter_anees(
    nees_values: NDArray[np.float64], first_stamp_ns: NDArray[np.int64]
) -> tuple[float | None, float | None]:
    """ANEES of the landmarks first seen in the first and in the last quarter of the log.

    Args:
        nees_values: ``(N,)`` NEES of the scored landmarks.
        first_stamp_ns: ``(N,)`` their first-sighting stamps, ns.

    Returns:
        ``(first, last)``: the mean NEES of those at or before the 0.25 quantile of the
        stamps and of those at or after the 0.75 quantile (``None`` without landmarks).
    """
    if nees_values.size == 0:
        return None, None
    lo, hi = np.quantile(first_stamp_ns.astype(np.float64), [0.25, 0.75])
    with np.errstate(invalid="ignore", over="ignore"):
        first = float(np.mean(nees_values[first_stamp_ns <= lo]))
        last = float(np.mean(nees_values[first_stamp_ns >= hi]))
    return first, last


def summarise(
    method: str,
    table: LandmarkTable,
    scores: LandmarkScores,
    updates: UpdateLog,
    *,
    gross_threshold: float = GROSS_ERROR_THRESHOLD,
    integrity_probability: float = INTEGRITY_PROBABILITY,
) -> MethodMetrics:
    """Reduce per-landmark scores and the update log to :class:`MethodMetrics`."""
    s = scores.scored
    err, rel, ne = scores.error_m[s], scores.rel_error[s], scores.nees[s]
    missing = scores.eligible & ~s
    codes, counts = np.unique(scores.reason[missing], return_counts=True)
    no_truth = {
        (REASONS[c] if c >= 0 else "not_in_truth"): int(k)
        for c, k in zip(codes, counts, strict=True)
    }
    gross = int((rel > gross_threshold).sum())
    applied = updates.applied
    n_upd = int(applied.sum())
    n_corr = int(updates.corrected.sum())
    n = int(s.sum())
    with np.errstate(invalid="ignore", over="ignore"):
        anees = float(np.mean(ne)) if n else None
    first_q, last_q = quarter_anees(ne, table.first_stamp_ns[s])
    return MethodMetrics(
        method=method,
        landmarks=int(table.ids.size),
        eligible=int(scores.eligible.sum()),
        scored=n,
        no_truth=no_truth,
        median_error_m=_q(err, 0.5),
        p90_error_m=_q(err, 0.9),
        median_rel_error=_q(rel, 0.5),
        p90_rel_error=_q(rel, 0.9),
        gross_errors=gross,
        gross_error_rate=gross / n if n else None,
        diverged=int((table.status == STATUS_DIVERGED).sum()),
        behind_camera=int((scores.depth_first <= 0).sum()),
        integrity=float((ne <= nees_threshold(integrity_probability)).mean()) if n else None,
        anees=anees,
        median_nees=_q(ne, 0.5),
        anees_first_quarter=first_q,
        anees_last_quarter=last_q,
        nees_rise=last_q / first_q if first_q and last_q is not None else None,
        updates=n_upd,
        corrected=n_corr,
        correction_rate=n_corr / n_upd if n_upd else None,
        mean_r=float(updates.r[applied].mean()) if n_upd else None,
    )
