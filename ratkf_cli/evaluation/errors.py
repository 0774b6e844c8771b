"""Errors of ``ratkf eval`` (all derive from :class:`ratkf_cli.errors.RatkfError`)."""

from __future__ import annotations

from ratkf_cli.errors import LogReadError, MissingInputError

__all__ = ["EvalError", "TruthSourceError"]


class EvalError(LogReadError):
    """An output log that cannot be evaluated (not a ratkf output, no map, unknown method)."""


class TruthSourceError(MissingInputError):
    """A truth source that is missing, unreadable or does not cover the run."""
