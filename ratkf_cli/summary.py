"""What a run did: the totals of each method and the run's counts, skips and warnings.

:class:`RunSummary` is what :func:`ratkf_cli.pipeline.run` returns; the CLI prints it as a
table and as ``--json`` (stable keys, see ``formats/README.md``).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass, field

from ratkf_cli.health import Health
from ratkf_cli.logio.topics import TopicSelection
from ratkf_cli.skips import SkipReason

__all__ = ["MethodSummary", "RunSummary"]


@dataclass(slots=True)
class MethodSummary:
    """Totals of one method over a run."""

    method: str
    landmarks: int = 0
    updates: int = 0
    corrected: int = 0
    rejected: int = 0
    diverged: int = 0
    r_sum: float = 0.0
    health: Health = field(default_factory=Health)

    @property
    def mean_r(self) -> float:
        """Mean correction coefficient over applied updates (1.0 when none)."""
        return self.r_sum / self.updates if self.updates else 1.0

    def to_dict(self) -> dict[str, object]:
        """JSON-ready figures."""
        return {
            "method": self.method,
            "landmarks": self.landmarks,
            "updates": self.updates,
            "corrected": self.corrected,
            "rejected": self.rejected,
            "diverged": self.diverged,
            "mean_r": self.mean_r,
            "health": self.health.to_dict(),
        }


@dataclass(slots=True)
class RunSummary:
    """What a run did; printed as a table by the CLI and as ``--json``.

    ``messages_copied``, ``attachments_copied`` and ``metadata_copied`` count the input
    messages, MCAP attachments and MCAP metadata records copied into the output.
    """

    input_path: str
    output_path: str
    topics: TopicSelection | None = None
    images_total: int = 0
    images_processed: int = 0
    messages_copied: int = 0
    attachments_copied: int = 0
    metadata_copied: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    first_skip: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    methods: dict[str, MethodSummary] = field(default_factory=dict)
    elapsed_s: float = 0.0
    tracker: str = ""
    tracker_reason: str = ""

    def skip(self, reason: SkipReason, detail: str) -> None:
        """Count one skipped message (or input record); the first of each reason keeps
        its detail. The counters are keyed by the reason's value (the JSON key)."""
        key = reason.value
        self.skipped[key] += 1
        self.first_skip.setdefault(key, detail)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready summary (stable keys)."""
        return {
            "input": self.input_path,
            "output": self.output_path,
            "topics": dataclasses.asdict(self.topics) if self.topics else None,
            "images_total": self.images_total,
            "images_processed": self.images_processed,
            "messages_copied": self.messages_copied,
            "attachments_copied": self.attachments_copied,
            "metadata_copied": self.metadata_copied,
            "skipped": dict(sorted(self.skipped.items())),
            "first_skip": dict(sorted(self.first_skip.items())),
            "warnings": list(self.warnings),
            "tracker": self.tracker,
            "tracker_reason": self.tracker_reason,
            "methods": [m.to_dict() for m in self.methods.values()],
            "elapsed_s": self.elapsed_s,
        }
