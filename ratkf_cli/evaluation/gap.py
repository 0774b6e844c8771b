"""Each method's gap to the offline optimum (``batch``), with and without truth.

``batch`` is the multi-view least-squares position of every track from all its sightings
with the same noise model (:mod:`ratkf_cli.estimation.offline`): the best that the same
data allow. Over the landmarks both maps hold (and, with truth, both scored):

- **error ratio** ``|X̂ₘ − X| / |X̂_batch − X|``: median and 90th percentile (needs truth;
  1 = as good as the optimum);
- **distance in batch σ** ``√(dᵀ C_batch⁻¹ d)``, ``d = X̂ₘ − X̂_batch``: median and 90th
  percentile (no truth needed: a real log still gets a measure of how far a filter is
  from what its data allow; about 1.5 when a filter is as far from the optimum as the
  optimum's own uncertainty).

Only landmarks whose ``batch`` solve converged (``updates > 0``) count, and only those
seen at least ``min_sightings`` times.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.evaluation.output_log import RunOutput

__all__ = ["REFERENCE_METHOD", "GapToBatch", "gap_to_batch", "gaps_without_truth"]

#: The method every other one is compared with.
REFERENCE_METHOD = "batch"


@dataclass(frozen=True, slots=True)
class GapToBatch:
    """The gap of one method to ``batch`` (``None`` where nothing could be compared).

    Attributes:
        method: the method compared.
        compared: landmarks in both maps (converged in ``batch``, enough sightings).
        scored: of those, landmarks scored against truth in both (0 without truth).
        median_error_ratio, p90_error_ratio: quantiles of error(method) / error(batch).
        median_sigma_distance, p90_sigma_distance: quantiles of the distance to the batch
            estimate in units of the batch σ (Mahalanobis with the batch covariance).
    """

    method: str
    compared: int
    scored: int = 0
    median_error_ratio: float | None = None
    p90_error_ratio: float | None = None
    median_sigma_distance: float | None = None
    p90_sigma_distance: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (the ``gap_to_batch`` object of ``ratkf eval --json``)."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


def _q(x: NDArray[np.float64], q: float) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.quantile(x, q)) if x.size else None


def _mahalanobis(d: NDArray[np.float64], C: NDArray[np.float64]) -> NDArray[np.float64]:
    """``√(dᵀ C⁻¹ d)`` of ``(N, 3)`` differences (inf where ``C`` is not positive definite)."""
    if d.shape[0] == 0:
        return np.zeros(0)
    lam, vec = np.linalg.eigh(0.5 * (C + np.swapaxes(C, 1, 2)))
    proj = np.einsum("nij,ni->nj", vec, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(lam > 0, proj**2 / np.where(lam > 0, lam, 1.0), np.inf)
    return np.sqrt(terms.sum(axis=1))


def gap_to_batch(
    table: LandmarkTable,
    batch: LandmarkTable,
    *,
    method: str,
    min_sightings: int = 6,
    error_m: NDArray[np.float64] | None = None,
    batch_error_m: NDArray[np.float64] | None = None,
    scored: NDArray[np.bool_] | None = None,
    batch_scored: NDArray[np.bool_] | None = None,
) -> GapToBatch:
    """The gap of the map ``table`` to the ``batch`` map (see the module).

    Args:
        table: the method's final map (``N`` landmarks).
        batch: the ``batch`` final map (``B`` landmarks).
        method: the method's name.
        min_sightings: landmarks seen fewer times (in ``batch``) are left out.
        error_m, scored: ``(N,)`` the method's errors against truth and which are scored
            (``ratkf eval``); ``None`` without truth.
        batch_error_m, batch_scored: ``(B,)`` the same for ``batch``.

    Returns:
        A :class:`GapToBatch`.
    """
    _, i, j = np.intersect1d(table.ids, batch.ids, assume_unique=True, return_indices=True)
    keep = (batch.updates[j] > 0) & (batch.sightings[j] >= min_sightings)
    i, j = i[keep], j[keep]
    dist = _mahalanobis(table.positions_xyz[i] - batch.positions_xyz[j], batch.covariances[j])
    out: dict[str, Any] = {
        "method": method,
        "compared": int(i.shape[0]),
        "median_sigma_distance": _q(dist, 0.5),
        "p90_sigma_distance": _q(dist, 0.9),
    }
    if error_m is not None and batch_error_m is not None:
        both = np.ones(i.shape[0], dtype=bool)
        if scored is not None:
            both &= scored[i]
        if batch_scored is not None:
            both &= batch_scored[j]
        e_m, e_b = error_m[i][both], batch_error_m[j][both]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = e_m / e_b
        out["scored"] = int(both.sum())
        out["median_error_ratio"] = _q(ratio, 0.5)
        out["p90_error_ratio"] = _q(ratio, 0.9)
    return GapToBatch(**out)


def gaps_without_truth(run: RunOutput, min_sightings: int = 6) -> dict[str, GapToBatch]:
    """The distance of every method's final map to the ``batch`` one, no truth needed.

    Args:
        run: a ``ratkf run`` output (:func:`~ratkf_cli.evaluation.read_run_output`).
        min_sightings: landmarks seen fewer times are left out.

    Returns:
        Per method other than ``batch``, in output order; empty when the run has no
        ``batch``.
    """
    ref = run.methods.get(REFERENCE_METHOD)
    if ref is None:
        return {}
    return {
        name: gap_to_batch(m.final_map, ref.final_map, method=name, min_sightings=min_sightings)
        for name, m in run.methods.items()
        if name != REFERENCE_METHOD
    }
