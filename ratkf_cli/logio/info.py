"""A description of a log for ``ratkf info``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from ratkf_cli.errors import MissingInputError
from ratkf_cli.logio.reader import open_log
from ratkf_cli.logio.topics import TopicSelection, select_topics

__all__ = ["LogInfo", "TopicSummary", "describe_log"]


@dataclass(frozen=True, slots=True)
class TopicSummary:
    """One topic: type, count and mean rate over the log's duration (Hz)."""

    topic: str
    msgtype: str
    count: int
    rate_hz: float


@dataclass(frozen=True, slots=True)
class LogInfo:
    """What a log holds and which topics ``ratkf run`` would read."""

    path: str
    container: str
    message_count: int
    start_ns: int
    end_ns: int
    topics: tuple[TopicSummary, ...]
    selection: TopicSelection | None
    selection_problem: str | None

    @property
    def duration_s(self) -> float:
        """Time between the first and the last message, seconds."""
        return (self.end_ns - self.start_ns) / 1e9

    def to_dict(self) -> dict[str, object]:
        """JSON-ready description (stable keys)."""
        return {
            "path": self.path,
            "container": self.container,
            "message_count": self.message_count,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "topics": [dataclasses.asdict(t) for t in self.topics],
            "run_selection": dataclasses.asdict(self.selection) if self.selection else None,
            "run_problem": self.selection_problem,
        }


def describe_log(
    path: str | Path, camera_topic: str | None = None, pose_topic: str | None = None
) -> LogInfo:
    """Read a log's index (not its messages) and describe it.

    Raises:
        LogReadError: the log cannot be opened.
    """
    with open_log(path) as log:
        topics = log.topics()
        duration = (log.end_ns - log.start_ns) / 1e9
        summaries = tuple(
            TopicSummary(t.topic, t.msgtype, t.count, t.count / duration if duration > 0 else 0.0)
            for t in topics
        )
        try:
            selection: TopicSelection | None = select_topics(
                topics, str(path), camera_topic, pose_topic
            )
            problem = None
        except MissingInputError as err:
            selection, problem = None, str(err)
        return LogInfo(
            path=str(path),
            container=log.container,
            message_count=log.message_count,
            start_ns=log.start_ns,
            end_ns=log.end_ns,
            topics=summaries,
            selection=selection,
            selection_problem=problem,
        )
