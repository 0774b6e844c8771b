"""Configuration of the landmark filters."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from ratkf_cli.errors import ConfigError

__all__ = ["DEFAULT_GATE_NIS", "FilterParams"]

#: Default NIS gate: the 99.99 % quantile of χ² with 2 degrees of freedom (≈ 18.42).
# χ² with 2 degrees of freedom has the closed-form quantile −2 ln(1 − p), which equals
# scipy.stats.chi2.ppf(p, 2) (tested) and keeps scipy.stats (1 s to import) off start-up.
DEFAULT_GATE_NIS: float = -2.0 * math.log(1.0 - 0.9999)


def _positive_finite(name: str, value: object) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ConfigError(f"{name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True, slots=True)
class FilterParams:
    """Parameters shared by every landmark filter method.

    Attributes:
        init_depth_m: depth (optical ``z``) of the undelayed initialisation on the viewing
            ray, metres.
        init_depth_sigma_m: initial standard deviation along the viewing ray, metres.
        pixel_sigma_px: observation noise standard deviation per pixel coordinate, pixels.
        gate_nis: NIS above which an update is rejected (``None`` disables the gate).
        gate_min_updates: only landmarks with at least this many applied updates are gated
            (the first updates of an undelayed landmark have a large, legitimate NIS).
        min_depth_m: cheirality margin, metres: a landmark closer than this to the image
            plane of the current camera is not updated, and the rational update never
            moves a landmark closer than this.
        guard_depth_fraction: the cheirality guard of the rational update keeps at least
            this fraction of the depth the landmark had before the update (in ``[0, 1)``;
            ``0`` keeps only ``min_depth_m``).
        tracker_drift_px: tracker drift, px per image of track age: the observation
            variance of a sighting ``k`` images after the first is
            ``pixel_sigma_px² + (tracker_drift_px · k)²``
            (:func:`~ratkf_cli.estimation.noise.pixel_variance`); 0 = white pixel noise only.
        residual_scaling: scale each landmark's covariance by its residual variance factor
            (:func:`~ratkf_cli.estimation.noise.variance_factor`): the tracker's correlated
            drift, which the per-update variance cannot carry, measured on the track's own
            residuals. The estimates do not change.
        drift_consider: report the covariance with the tracker drift as a consider
            parameter: a velocity ``N(0, tracker_drift_px²)`` shared by a track's
            sightings (:func:`~ratkf_cli.estimation.noise.drift_sensitivity_step`). The
            estimates do not change.
        misfit_scaling: scale each landmark's covariance by its tracker misfit factor
            (:func:`~ratkf_cli.estimation.tails.misfit_factor`): tracks whose patch fits
            worse than their image's typical ones (a corner on a depth edge). Needs the
            misfits the update is given; the estimates do not change.
        misfit_weighting: ``batch`` only: the pixel variance of each sighting times
            ``max(1, m²)``, ``m`` its tracker misfit (the filters do not use it: measured,
            it costs their p90 error). Changes ``batch``'s estimates, not ``refined``'s.
        init_inverse_depth_sigma: initial standard deviation of the inverse depth ``ρ``
            (``idp``, ``idp-rational``), 1/m; ``None`` = ``1 / init_depth_m`` (the ±2σ
            interval of ``ρ`` then spans depths from a third of the initial depth to
            infinity).
        ukf_alpha: spread ``α`` of the scaled (Merwe) sigma points of ``ukf``.
        ukf_beta: ``β`` of the sigma-point covariance weights (2 is optimal for Gaussians).
        ukf_kappa: ``κ`` of the sigma points.
        pf_particles: particles per landmark of ``pf``.
        seed: seed of the random numbers of ``pf`` (sampling, resampling).

    Raises:
        ConfigError: for a non-positive or non-finite value (quoted with ``!r``).
    """

    init_depth_m: float = 3.0
    init_depth_sigma_m: float = 1.5
    pixel_sigma_px: float = 1.0
    gate_nis: float | None = DEFAULT_GATE_NIS
    gate_min_updates: int = 3
    min_depth_m: float = 1e-3
    guard_depth_fraction: float = 0.1
    tracker_drift_px: float = 0.0
    residual_scaling: bool = False
    drift_consider: bool = False
    misfit_scaling: bool = False
    misfit_weighting: bool = False
    init_inverse_depth_sigma: float | None = None
    ukf_alpha: float = 1.0
    ukf_beta: float = 2.0
    ukf_kappa: float = 0.0
    pf_particles: int = 500
    seed: int = 0

    @property
    def inverse_depth_sigma(self) -> float:
        """Initial σ of the inverse depth, 1/m (``init_inverse_depth_sigma`` or ``1/d₀``)."""
        if self.init_inverse_depth_sigma is not None:
            return float(self.init_inverse_depth_sigma)
        return 1.0 / float(self.init_depth_m)

    def __post_init__(self) -> None:
        _positive_finite("init_depth_m", self.init_depth_m)
        _positive_finite("init_depth_sigma_m", self.init_depth_sigma_m)
        _positive_finite("pixel_sigma_px", self.pixel_sigma_px)
        if self.gate_nis is not None:
            _positive_finite("gate_nis", self.gate_nis)
        if (
            isinstance(self.gate_min_updates, bool)
            or not isinstance(self.gate_min_updates, numbers.Integral)
            or self.gate_min_updates < 0
        ):
            raise ConfigError(
                f"gate_min_updates must be a non-negative integer, got {self.gate_min_updates!r}"
            )
        _positive_finite("min_depth_m", self.min_depth_m)
        g = self.guard_depth_fraction
        if (
            isinstance(g, bool)
            or not isinstance(g, numbers.Real)
            or not math.isfinite(g)
            or not 0.0 <= g < 1.0
        ):
            raise ConfigError(f"guard_depth_fraction must be in [0, 1), got {g!r}")
        d = self.tracker_drift_px
        if (
            isinstance(d, bool)
            or not isinstance(d, numbers.Real)
            or not math.isfinite(d)
            or d < 0.0
        ):
            raise ConfigError(f"tracker_drift_px must be a finite number >= 0, got {d!r}")
        for name in ("residual_scaling", "drift_consider", "misfit_scaling", "misfit_weighting"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.init_inverse_depth_sigma is not None:
            _positive_finite("init_inverse_depth_sigma", self.init_inverse_depth_sigma)
        _positive_finite("ukf_alpha", self.ukf_alpha)
        for name in ("ukf_beta", "ukf_kappa"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise ConfigError(f"{name} must be a finite number, got {v!r}")
        if self.ukf_alpha**2 * (3.0 + self.ukf_kappa) <= 0.0:
            raise ConfigError(
                f"ukf_alpha² (3 + ukf_kappa) must be > 0, got alpha {self.ukf_alpha!r}, "
                f"kappa {self.ukf_kappa!r}"
            )
        for name in ("pf_particles", "seed"):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, numbers.Integral)
                or v < (2 if name == "pf_particles" else 0)
            ):
                raise ConfigError(
                    f"{name} must be an integer >= {2 if name == 'pf_particles' else 0}, got {v!r}"
                )
