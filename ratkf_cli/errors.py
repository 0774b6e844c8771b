"""The one exception hierarchy of ratkf.

Every error caused by bad input or a bad invocation derives from :class:`RatkfError`;
the CLI turns it into one ``Error: ...`` line and exit status 1. Anything else is a bug
and keeps its traceback.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "PLOT_INSTALL_HINT",
    "ConfigError",
    "LogReadError",
    "LogWriteError",
    "MissingInputError",
    "RatkfError",
    "SyncError",
    "write_failed",
]


#: How to get matplotlib (the ``plot`` extra), in the words of an error message: the
#: command works from a clone, where ratkf is installed from.
PLOT_INSTALL_HINT = "install the plot extra: python -m pip install '.[plot]' in the ratkf clone"


class RatkfError(Exception):
    """Root of every ratkf error caused by input, configuration or environment."""


class ConfigError(RatkfError):
    """An invalid option value or configuration file."""


class LogReadError(RatkfError):
    """A log that cannot be opened or decoded (missing, empty, corrupt, unknown format)."""


class MissingInputError(LogReadError):
    """A readable log that lacks an input the job needs (images, poses, CameraInfo)."""


class LogWriteError(RatkfError):
    """The output log cannot be written (existing file, unwritable directory, full disk)."""


def write_failed(path: Path, what: str, err: OSError) -> LogWriteError:
    """The error of a failed write of the output ``path``:
    ``PATH: write failed (WHAT): No space left on device``."""
    return LogWriteError(f"{path}: write failed ({what}): {err.strerror or err}")


class SyncError(RatkfError):
    """Streams cannot be related (no transform chain between frames, no pose overlap)."""
