"""The content of ``/diagnostics`` and of the means of ``/ratkf/<m>/diagnostics``.

Plain values (levels, names, key/value strings) that the CDR encoders of
:mod:`ratkf_cli.output.cdr` write: one ``diagnostic_msgs/DiagnosticStatus`` per method,
its level from the diverged fraction and the health verdict, and one ``ratkf/input``
status of the skipped input messages.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence

from ratkf_cli.estimation.records import FrameCounts
from ratkf_cli.health.verdict import LEVELS, Health
from ratkf_cli.topics import INPUT_STATUS_NAME, method_status_name

__all__ = [
    "DIVERGED_ERROR_FRACTION",
    "DIVERGED_WARN_FRACTION",
    "diagnostic_status_level",
    "diagnostic_statuses",
    "frame_means",
]


#: ``/diagnostics`` level thresholds on the diverged fraction of landmarks:
#: ``OK`` below :data:`DIVERGED_WARN_FRACTION`, ``WARN`` from it, ``ERROR`` from
#: :data:`DIVERGED_ERROR_FRACTION`.
DIVERGED_WARN_FRACTION = 0.05
DIVERGED_ERROR_FRACTION = 0.20


def _finite_or(value: float, default: float) -> float:
    value = float(value)
    return value if math.isfinite(value) else default


def frame_means(counts: FrameCounts) -> tuple[float, float, int]:
    """The ``mean_nis`` and ``mean_r`` written by :func:`frame_diagnostics`.

    Args:
        counts: the image's counts.

    Returns:
        ``(mean_nis, mean_r, replaced)``: a non-finite ``mean_nis`` becomes 0 and a
        non-finite ``mean_r`` 1 (the values of "no update"); ``replaced`` counts the
        means replaced although ``counts.updated > 0`` (with no update a NaN mean is
        expected, not an anomaly).
    """
    raw_nis, raw_r = float(counts.mean_nis), float(counts.mean_r)
    mean_nis, mean_r = _finite_or(raw_nis, 0.0), _finite_or(raw_r, 1.0)
    replaced = 0
    if int(counts.updated) > 0:
        replaced = int(not math.isfinite(raw_nis)) + int(not math.isfinite(raw_r))
    return mean_nis, mean_r, replaced


def diagnostic_status_level(diverged: int, total: int) -> int:
    """``diagnostic_msgs/DiagnosticStatus`` level of a method.

    Args:
        diverged: landmarks with ``STATUS_DIVERGED`` so far.
        total: landmarks created so far.

    Returns:
        ``OK`` (0) when the diverged fraction is below :data:`DIVERGED_WARN_FRACTION` (or
        there are no landmarks), ``WARN`` (1) from it, ``ERROR`` (2) from
        :data:`DIVERGED_ERROR_FRACTION`.
    """
    if total <= 0:
        return 0
    fraction = diverged / total
    if fraction >= DIVERGED_ERROR_FRACTION:
        return 2
    if fraction >= DIVERGED_WARN_FRACTION:
        return 1
    return 0


def diagnostic_statuses(
    image_topic: str,
    entries: Sequence[tuple[str, FrameCounts, int, int]],
    skipped: Mapping[str, int] | None = None,
    health: Mapping[str, Health] | None = None,
) -> list[tuple[int, str, str, str, list[tuple[str, str]]]]:
    """The statuses of one image's ``/diagnostics`` message, as plain values.

    A method with a health verdict gets the worse of its divergence level and the
    verdict's (``warn`` = WARN, ``bad`` = ERROR), the verdict and its finding codes after
    the message, and the keys ``health`` (verdict), ``health/<code>`` (level and message
    of each finding) and ``health_json`` (the verdict as ``--json`` prints it).

    Args:
        image_topic: input image topic (reported as key ``image_topic``).
        entries: per method ``(method, counts, landmarks_total, nonfinite_dropped)``:
            ``landmarks_total`` = landmarks created so far, ``nonfinite_dropped`` = rows
            left out of the method's messages so far for a non-finite value.
        skipped: input messages skipped so far, per reason; ``None`` writes no input status.
        health: the health verdict per method (the last image of a run carries it), or
            ``None``.

    Each method's status is named ``ratkf/<method>``, level by
    :func:`diagnostic_status_level`, hardware_id ``ratkf``; then, with ``skipped``, a
    status ``ratkf/input`` (WARN when anything was skipped) whose values are the skip
    counts per reason.

    Returns:
        One ``(level, name, message, hardware_id, [(key, value), ...])`` per status, in
        message order.
    """
    statuses: list[tuple[int, str, str, str, list[tuple[str, str]]]] = []
    for method, counts, total, dropped in entries:
        diverged = int(counts.diverged_total)
        fraction = diverged / total if total > 0 else 0.0
        level = diagnostic_status_level(diverged, total)
        values = [
            ("image_topic", image_topic),
            ("tracked", str(int(counts.tracked))),
            ("initialized", str(int(counts.initialized))),
            ("updated", str(int(counts.updated))),
            ("corrected", str(int(counts.corrected))),
            ("rejected", str(int(counts.rejected))),
            ("diverged_total", str(diverged)),
            ("landmarks_total", str(int(total))),
            ("diverged_fraction", f"{fraction:.6g}"),
            ("mean_nis", f"{_finite_or(counts.mean_nis, 0.0):.6g}"),
            ("mean_r", f"{_finite_or(counts.mean_r, 1.0):.6g}"),
            ("nonfinite_dropped", str(int(dropped))),
        ]
        message = f"{diverged} of {total} landmarks diverged ({100.0 * fraction:.1f}%)"
        verdict = None if health is None else health.get(method)
        if verdict is not None:
            level = max(level, LEVELS.index(verdict.verdict))
            codes = ", ".join(f.code for f in verdict.findings)
            message += f"; health {verdict.verdict}" + (f" ({codes})" if codes else "")
            values.append(("health", verdict.verdict))
            values += [(f"health/{f.code}", f"{f.level}: {f.message}") for f in verdict.findings]
            values.append(("health_json", json.dumps(verdict.to_dict(), sort_keys=True)))
        statuses.append((level, method_status_name(method), message, "ratkf", values))
    if skipped is not None:
        total_skipped = sum(skipped.values())
        statuses.append(
            (
                1 if total_skipped else 0,
                INPUT_STATUS_NAME,
                f"{total_skipped} input messages skipped",
                "ratkf",
                [(k, str(int(v))) for k, v in sorted(skipped.items())],
            )
        )
    return statuses
