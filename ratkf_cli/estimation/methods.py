"""Every estimation method behind one factory, :func:`make_filter`."""

from __future__ import annotations

from ratkf_cli.errors import ConfigError
from ratkf_cli.estimation.bank import LandmarkFilterBank
from ratkf_cli.estimation.idp import IdpFilterBank
from ratkf_cli.estimation.offline_bank import OfflineBank
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.pf import PfFilterBank
from ratkf_cli.estimation.refine import RefinedBank
from ratkf_cli.estimation.ukf import UkfFilterBank

__all__ = ["FILTER_METHODS", "METHODS", "make_filter"]

_BANKS: dict[str, type[LandmarkFilterBank]] = {
    "ekf": LandmarkFilterBank,
    "rational": LandmarkFilterBank,
    "ukf": UkfFilterBank,
    "idp": IdpFilterBank,
    "idp-rational": IdpFilterBank,
    "pf": PfFilterBank,
    "batch": OfflineBank,
    "refined": RefinedBank,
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
    return _BANKS[method](method, params)
