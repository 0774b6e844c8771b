"""Outputs being written, so that an interrupted process can remove them.

Every writer of ``OUT.partial`` (a file, or a staging directory) tracks it here from just
before creating it until it is renamed or removed. A signal can land between any two
bytecodes, also where no ``try``/``with`` covers the file yet (between ``open`` and the
``with`` statement, inside ``__enter__`` or ``close``); the command line's interrupt
handler then calls :func:`remove_all`, so no ``.partial`` outlives the process.
"""

from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path

__all__ = ["remove_all", "track", "untrack"]

_LOCK = threading.Lock()
_PENDING: dict[Path, None] = {}


def track(path: Path) -> None:
    """Note that ``path`` (a ``.partial`` file or directory) is about to be created."""
    with _LOCK:
        _PENDING[Path(path)] = None


def untrack(path: Path) -> None:
    """``path`` was renamed into place or removed: nothing to clean up any more."""
    with _LOCK:
        _PENDING.pop(Path(path), None)


def remove_all() -> list[Path]:
    """Remove every tracked path that still exists; the paths removed.

    Errors are ignored: this runs while the process is being interrupted.
    """
    with _LOCK:
        paths = list(_PENDING)
        _PENDING.clear()
    removed = []
    for path in paths:
        try:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                os.unlink(path)
        except OSError:
            continue
        removed.append(path)
    return removed
