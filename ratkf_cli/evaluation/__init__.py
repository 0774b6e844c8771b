"""Landmark evaluation against ground truth: ``ratkf eval``.

Entry point: :func:`evaluate` with an :class:`EvalConfig`; it reads a ``ratkf run`` output
(:func:`read_run_output`), gets each landmark's true point from a truth source
(:mod:`ratkf_cli.evaluation.truth`: simulator scene truth, a depth image topic, or a file of
known points), computes :class:`MethodMetrics` and optionally writes PNG plots
(:mod:`ratkf_cli.evaluation.plots`, needs matplotlib). The library never prints; errors derive
from :class:`ratkf_cli.errors.RatkfError`.
"""

from __future__ import annotations

from ratkf_cli.evaluation.errors import EvalError, TruthSourceError
from ratkf_cli.evaluation.evaluate import (
    EVAL_SCHEMA,
    EVAL_SCHEMA_VERSION,
    EvalConfig,
    EvalReport,
    evaluate,
    report_json,
    truth_kind,
)
from ratkf_cli.evaluation.gap import GapToBatch, gap_to_batch, gaps_without_truth
from ratkf_cli.evaluation.metrics import (
    GROSS_ERROR_THRESHOLD,
    INTEGRITY_PROBABILITY,
    LandmarkScores,
    MethodMetrics,
    nees,
    nees_threshold,
)
from ratkf_cli.evaluation.output_log import RunOutput, read_run_output
from ratkf_cli.evaluation.truth import REASONS, Sightings, TruthPoints

__all__ = [
    "EVAL_SCHEMA",
    "EVAL_SCHEMA_VERSION",
    "GROSS_ERROR_THRESHOLD",
    "INTEGRITY_PROBABILITY",
    "REASONS",
    "EvalConfig",
    "EvalError",
    "EvalReport",
    "GapToBatch",
    "LandmarkScores",
    "MethodMetrics",
    "RunOutput",
    "Sightings",
    "TruthPoints",
    "TruthSourceError",
    "evaluate",
    "gap_to_batch",
    "gaps_without_truth",
    "nees",
    "nees_threshold",
    "read_run_output",
    "report_json",
    "truth_kind",
]
