"""Whether to trust a run: a health verdict per method computed from the run itself.

:func:`judge` turns the figures of a run (:class:`MethodFacts`, :class:`RunFacts`) into a
:class:`Health` verdict (``ok``, ``warn``, ``bad``) with one :class:`Finding` per problem;
:class:`MethodStats` and :class:`TrackStats` collect those figures while the run streams.
"""

from __future__ import annotations

from ratkf_cli.health.stats import MethodStats, TrackStats, explained_shift_variance
from ratkf_cli.health.verdict import (
    CHI2_2_MEDIAN,
    CHI2_2_Q99,
    LEVELS,
    Finding,
    Health,
    MethodFacts,
    RunFacts,
    judge,
    worst_level,
)

__all__ = [
    "CHI2_2_MEDIAN",
    "CHI2_2_Q99",
    "LEVELS",
    "Finding",
    "Health",
    "MethodFacts",
    "MethodStats",
    "RunFacts",
    "TrackStats",
    "explained_shift_variance",
    "judge",
    "worst_level",
]
