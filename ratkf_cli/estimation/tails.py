"""The filters' honest tails: drift sensitivity and residual variance factor per landmark.

A bank keeps, per landmark, the drift sensitivity ``B`` (``_drift_B``, ``(N, 3, 2)``), the
sum of its white-noise residuals (``_res_sq``) and its variance factor ``λ`` (``_lam``);
its own covariance ``P`` is the filter's, and what it reports is ``λ (P + δ² B Bᵀ)``
(:mod:`~ratkf_cli.estimation.noise`: "Drift as a consider parameter", "Residual
variance factor"), times the tracker misfit factor ``μ`` of ``_misfit_sq`` / ``_misfit_n``
("Tracker misfit factor"). None changes a gain or an estimate.

With the drift consider term on, ``λ`` reads the residuals against the noise the reported
covariance already assumes, ``W = (σpx² + (δ k)²) I + J Σ Jᵀ`` (the drift variance of
:func:`~ratkf_cli.estimation.noise.pixel_variance` at the sighting's age ``k``): a track
whose residuals the modelled drift explains keeps ``λ = 1`` instead of counting that drift
a second time on top of ``δ² B Bᵀ``, while a track off by more than the model allows (a
linearisation failure, a drift many times ``δ``) still gets ``λ > 1``. ``batch`` does the
same with its weighted variance; ``refined`` keeps the white-noise ``W`` (its map's
precision line was measured with it, issue 25). Without the consider term ``λ`` is read
against the white noise: it is then the only term that sees a correlated drift.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.bank_inputs import as_ids, first_occurrences
from ratkf_cli.estimation.kernel import StepDiagnostics
from ratkf_cli.estimation.noise import (
    drift_sensitivity_rows,
    projection_jacobian_rows,
    variance_factor,
    white_residual_sq,
)
from ratkf_cli.estimation.observation import (
    check_intrinsics,
    check_pose,
)
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.records import STATUS_TRACKED
from ratkf_cli.geometry.pose import CameraPose

__all__ = [
    "MISFIT_POWER",
    "add_misfits",
    "misfit_factor",
    "reported_covariances",
    "tails_on",
    "update_tails",
]

F64 = NDArray[np.float64]


#: Power of :func:`misfit_factor` on a track's mean squared misfit (measured on two
#: simulated logs, README "The tails, measured": 2 leaves the depth-edge tracks
#: overconfident, 4 halfway).
MISFIT_POWER = 3.0


def misfit_factor(
    misfit_sq_sum: NDArray[np.float64], counted: NDArray[np.integer] | NDArray[np.floating]
) -> NDArray[np.float64]:
    """Tracker misfit factor ``μ = max(1, Σ m² / n)³`` per landmark
    (:mod:`~ratkf_cli.estimation.noise`, "Tracker misfit factor").

    Args:
        misfit_sq_sum: ``(M,)`` sums of the squared misfits ``m²`` of a landmark's
            sightings (dimensionless; :attr:`~ratkf_cli.tracking.TrackFrame.misfit`).
        counted: ``(M,)`` how many sightings had a misfit (0: none, ``μ = 1``).

    Returns:
        ``(M,)`` factors ``≥ 1`` that scale the landmark's reported covariance.
    """
    n = np.asarray(counted, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean_sq = np.asarray(misfit_sq_sum, dtype=np.float64) / n
    mu = np.where((n > 0) & (mean_sq > 1.0), mean_sq, 1.0) ** MISFIT_POWER
    return np.asarray(mu, dtype=np.float64)


def add_misfits(bank: Any, ids: NDArray[np.uint64], misfit: NDArray[np.floating]) -> None:
    """Add the squares of the tracker misfits of these sightings to their landmarks' sums
    (:meth:`~ratkf_cli.estimation.bank.LandmarkFilterBank.add_misfits`)."""
    ids_a = as_ids(ids)
    m = np.asarray(misfit, dtype=np.float64).reshape(-1)
    if m.shape != ids_a.shape:
        raise ValueError(f"misfit must have shape {ids_a.shape!r}, got {m.shape!r}")
    if not bank.params.misfit_scaling or ids_a.shape[0] == 0:
        return
    keep, _ = first_occurrences(ids_a)
    known, rows = bank._lookup(ids_a[keep])
    use = known & np.isfinite(m[keep])
    rows = rows[use]
    tracked = bank._status.take(rows) == STATUS_TRACKED
    rows, values = rows[tracked], m[keep][use][tracked]
    bank._misfit_sq[rows] += values * values  # rows are unique
    bank._misfit_n[rows] += 1.0


def tails_on(params: FilterParams) -> bool:
    """Whether ``params`` asks for any tail term (a bank then carries them)."""
    return bool(params.residual_scaling or params.drift_consider or params.misfit_scaling)


def update_tails(
    bank: Any,
    rows: NDArray[np.intp],
    step: StepDiagnostics,
    image: tuple[F64, F64, CameraPose],
    prior: tuple[F64, F64] | None,
    sightings: NDArray[np.uint32],
) -> F64:
    """Carry the updated landmarks' drift sensitivity and residual variance factor.

    Args:
        bank: the :class:`~ratkf_cli.estimation.bank.LandmarkFilterBank` (its
            ``params``, ``_drift_B``, ``_res_sq``, ``_lam``, ``_updates`` arrays).
        rows: ``(M,)`` the rows just updated; ``step``: the kernel's result for them
            (``applied``, ``sigma_depth``).
        image: ``z`` ``(M, 2)`` their pixels, ``K`` and the pose of the image.
        prior: Cartesian ``(M, 3)`` points and ``(M, 3, 3)`` covariances before the update
            (``None`` when :func:`tails_on` is false: nothing to carry).
        sightings: ``(M,)`` sightings including this one.

    Returns:
        ``(M,)`` the depth σ to report: the kernel's, times the square root of the
        reported covariance over the filter's own (the ratio of their traces).
    """
    if prior is None:
        return step.sigma_depth
    z, K, pose = image
    applied = step.applied
    every = bool(applied.all())  # the usual case: no gathers of the applied rows
    done = rows if every else rows[applied]
    p = bank.params
    if done.shape[0]:
        R, t, cov, pivot = check_pose(pose)
        KR = check_intrinsics(K) @ R.T
        X, P = bank._positions_covariances(done)
        age = (sightings if every else sightings[applied]).astype(np.float64) - 1.0
        if p.residual_scaling:
            z_done = z if every else z[applied]
            # against the noise the reported covariance assumes (white + drift (δ k)²,
            # noise.py "Residual variance factor"): the drift is not counted twice
            drift_var = (float(p.tracker_drift_px) * age) ** 2 if p.drift_consider else None
            q = white_residual_sq(z_done, X, KR, t, cov, pivot, float(p.pixel_sigma_px), drift_var)
            res_sq = bank._res_sq.take(done) + q  # rows are unique: as += on them
            bank._res_sq[done] = res_sq
            bank._lam[done] = variance_factor(res_sq, bank._updates.take(done) + 1)
        if p.drift_consider and float(p.tracker_drift_px) > 0.0:
            X0, P0 = prior if every else (prior[0][applied], prior[1][applied])
            Hr = projection_jacobian_rows(KR, (X0 - t) @ KR.T)
            B = bank._drift_B.take(done, axis=0)
            bank._drift_B[done] = drift_sensitivity_rows(B, P0, P, Hr, age)
    trace_model, trace_out = _traces(bank, rows, prior[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = trace_out / trace_model
    return np.asarray(
        step.sigma_depth * np.sqrt(np.where(np.isfinite(ratio) & (ratio > 0), ratio, 1.0))
    )


def _traces(bank: Any, rows: NDArray[np.intp], P: F64) -> tuple[F64, F64]:
    """``(M,)`` traces of ``P`` and of :func:`reported_covariances` of it, without forming the
    latter: the same sums of the same diagonal entries (``λ (Pᵢᵢ + δ² Σⱼ Bᵢⱼ²)``)."""
    p = bank.params
    diag = [P[:, i, i] for i in range(3)]
    trace_model = diag[0] + diag[1] + diag[2]
    if p.drift_consider and float(p.tracker_drift_px) > 0.0:
        B = bank._drift_B.take(rows, axis=0)
        d2 = float(p.tracker_drift_px) ** 2
        diag = [
            diag[i] + d2 * (B[:, i, 0] * B[:, i, 0] + B[:, i, 1] * B[:, i, 1]) for i in range(3)
        ]
    if p.residual_scaling or p.misfit_scaling:
        lam = _scale(bank, rows)
        diag = [d * lam for d in diag]
    return trace_model, diag[0] + diag[1] + diag[2]


def _scale(bank: Any, rows: NDArray[np.intp]) -> F64:
    """``(M,)`` the factor the covariances of ``rows`` are scaled by: ``λ μ`` (each 1 when
    its term is off)."""
    p = bank.params
    lam = bank._lam.take(rows) if p.residual_scaling else np.ones(rows.shape[0])
    if p.misfit_scaling:
        lam = lam * misfit_factor(bank._misfit_sq.take(rows), bank._misfit_n.take(rows))
    return np.asarray(lam, dtype=np.float64)


def reported_covariances(bank: Any, rows: NDArray[np.intp], P: F64) -> F64:
    """The covariances a bank reports for ``rows`` from their own ``(M, 3, 3)`` ``P``:
    ``λ μ (P + δ² B Bᵀ)``, m²."""
    p = bank.params
    if not tails_on(p):
        return P
    out = P
    if p.drift_consider and float(p.tracker_drift_px) > 0.0:
        B = bank._drift_B.take(rows, axis=0)
        # δ² B Bᵀ, each entry δ² (Bᵢ₀ Bⱼ₀ + Bᵢ₁ Bⱼ₁) (the same number at (i, j) and (j, i))
        BBt = B[:, :, 0, None] * B[:, None, :, 0]
        BBt += B[:, :, 1, None] * B[:, None, :, 1]
        BBt *= float(p.tracker_drift_px) ** 2
        out = P + BBt
    if p.residual_scaling or p.misfit_scaling:
        out = out * _scale(bank, rows)[:, None, None]
    return np.asarray(out, dtype=np.float64)
