"""Errors of the simulator (all derive from :class:`ratkf_cli.errors.RatkfError`).

Bad scenario parameters raise :class:`ratkf_cli.errors.ConfigError`; an unwritable or existing
output raises :class:`ratkf_cli.errors.LogWriteError`.
"""

from __future__ import annotations

from ratkf_cli.errors import LogReadError

__all__ = ["TruthError"]


class TruthError(LogReadError):
    """A truth file that cannot be read, or a query it cannot answer (unknown stamp)."""
