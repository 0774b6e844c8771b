"""Landmark estimation: batched Kalman filters, rational-corrected and others (numpy/scipy only).

Methods (:data:`METHODS`): ``ekf``, ``rational``, ``ukf``, ``idp``, ``idp-rational``, ``pf``,
``batch`` (the offline reference: multi-view least squares, it uses the future) and
``refined`` (``batch`` with outlier rejection: the refined final map, :mod:`.refine`).

The rational correction is Féraud, Chapuis, Aufrère and Checchin, "Improving results of
rational non-linear observation functions using a Kalman filter correction" (FUSION 2011).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ratkf_cli.estimation.methods import FILTER_METHODS, METHODS, make_filter
from ratkf_cli.estimation.params import DEFAULT_GATE_NIS, FilterParams
from ratkf_cli.estimation.records import (
    FLAG_CHEIRALITY_GUARD,
    FLAG_CORRECTED,
    FLAG_GATED,
    FLAG_NEGATIVE_DEPTH,
    FLAG_NOT_CONVERGED,
    STATUS_DIVERGED,
    STATUS_LOST,
    STATUS_TRACKED,
    FrameCounts,
    LandmarkTable,
    UpdateBatch,
)

__all__ = [
    "DEFAULT_GATE_NIS",
    "FLAG_CHEIRALITY_GUARD",
    "FILTER_METHODS",
    "FLAG_CORRECTED",
    "FLAG_GATED",
    "FLAG_NEGATIVE_DEPTH",
    "FLAG_NOT_CONVERGED",
    "METHODS",
    "STATUS_DIVERGED",
    "STATUS_LOST",
    "STATUS_TRACKED",
    "FilterParams",
    "FrameCounts",
    "LandmarkFilterBank",
    "LandmarkTable",
    "UpdateBatch",
    "make_filter",
    "rational_coefficients",
]

if TYPE_CHECKING:
    from ratkf_cli.estimation.bank import LandmarkFilterBank
    from ratkf_cli.estimation.rational import rational_coefficients

#: Names imported on first use (``ratkf info`` and the configuration need no filter code).
_LAZY = {"LandmarkFilterBank": "bank", "rational_coefficients": "rational"}


def __getattr__(name: str) -> Any:
    """The filter code's names, imported on first use (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value
