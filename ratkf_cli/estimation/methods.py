"""Every estimation method behind one factory, :func:`make_filter`."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ratkf_cli.errors import ConfigError
from ratkf_cli.estimation.params import FilterParams

if TYPE_CHECKING:
    from ratkf_cli.estimation.bank import LandmarkFilterBank

__all__ = ["FILTER_METHODS", "METHODS", "make_filter"]

#: ``method -> (module under ratkf_cli.estimation, bank class)``: a bank's module is
#: imported when a bank of it is made (a run of one method does not import the others).
_BANKS: dict[str, tuple[str, str]] = {
    "ekf": ("bank", "LandmarkFilterBank"),
    "rational": ("bank", "LandmarkFilterBank"),
    "ukf": ("ukf", "UkfFilterBank"),
    "idp": ("idp", "IdpFilterBank"),
    "idp-rational": ("idp", "IdpFilterBank"),
    "pf": ("pf", "PfFilterBank"),
    "batch": ("offline_bank", "OfflineBank"),
    "refined": ("refine", "RefinedBank"),
}

#: Estimation methods known to :func:`make_filter` (``--method`` choices):
#: ``ekf`` (plain EKF, the baseline that diverges), ``rational`` (the paper, default),
#: ``ukf`` (unscented), ``idp`` / ``idp-rational`` (anchored inverse depth, plain and
#: corrected), ``pf`` (a particle filter per landmark, slow, for comparison) and ``batch``
#: (the offline reference: each track's multi-view least-squares optimum over all its
#: sightings, solved when the track ends; it uses the future, so it is not a filter) and
#: ``refined`` (``batch`` with outlier rejection by reprojection error and triangulation
#: angle: the refined final map, :mod:`ratkf_cli.estimation.refine`).
METHODS: tuple[str, ...] = tuple(_BANKS)
#: The methods that are filters (every method but the offline ones ``batch``, ``refined``).
FILTER_METHODS: tuple[str, ...] = tuple(m for m in _BANKS if m not in ("batch", "refined"))


def make_filter(method: str, params: FilterParams) -> LandmarkFilterBank:
    """Create an empty filter bank for ``method`` (one of :data:`METHODS`).

    Every bank has the same interface (``initialize``, ``update``, ``mark_lost``,
    ``table``, ``frame_counts``, ``diverged_total``, ``len``) and its :meth:`table` gives
    Cartesian positions and 3×3 covariances whatever its internal state.

    Raises:
        ConfigError: for an unknown method (the message lists the known ones) or params
            that are not a :class:`FilterParams`.
    """
    if method not in _BANKS:
        raise ConfigError(f"unknown method {method!r} (known: {', '.join(METHODS)})")
    if not isinstance(params, FilterParams):
        raise ConfigError(f"params must be a FilterParams, got {type(params).__name__!r}")
    module, name = _BANKS[method]
    bank: type[LandmarkFilterBank] = getattr(
        importlib.import_module(f"ratkf_cli.estimation.{module}"), name
    )
    return bank(method, params)
