"""Configuration of the landmark filters."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from scipy.stats import chi2

from ratkf_cli.errors import ConfigError

__all__ = ["DEFAULT_GATE_NIS", "FilterParams"]

#: Default NIS gate: the 99.99 % quantile of χ² with 2 degrees of freedom (≈ 18.42).
DEFAULT_GATE_NIS: float = float(chi2.ppf(0.9999, 2))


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
