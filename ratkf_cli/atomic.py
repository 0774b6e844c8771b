"""Atomic file writes: ``OUT`` appears complete and durable, or not at all.

Every writer of a ratkf output (the output MCAP, ``ratkf convert``, ``ratkf simulate``,
the batch summaries, the report and layout files) writes ``<name>.partial`` in the
folder of ``<name>`` and renames it when complete:

1. :meth:`AtomicFile.open` tracks the partial file in :mod:`ratkf_cli.partials` (so an
   interrupt removes it, also before any ``try`` covers it) and creates it;
2. :meth:`AtomicFile.commit` flushes and fsyncs the file, closes it, renames it onto
   ``<name>`` (``os.replace``: atomic on POSIX, same folder hence same file system) and
   fsyncs the folder, so that after a crash the new name points at the whole file;
3. :meth:`AtomicFile.discard`, on any error, closes and removes the partial file.

:func:`write_atomic` does the three for a small file held in memory. Writers whose
library opens the file itself (rosbags, a bag directory) sync it with :func:`sync_path`
before their own rename and the folder with :func:`fsync_directory` after it.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import IO

from ratkf_cli import partials

__all__ = ["AtomicFile", "fsync_directory", "partial_path", "sync_path", "write_atomic"]


def partial_path(path: Path) -> Path:
    """``<name>.partial`` beside ``path`` (the file written until the rename)."""
    path = Path(path)
    return path.with_name(f"{path.name}.partial")


class AtomicFile:
    """One file written as ``<name>.partial`` and renamed to ``<name>`` when complete.

    Example::

        target = AtomicFile(Path("out.json"))
        stream = target.open()
        try:
            stream.write(data)
            target.commit()
        except BaseException:
            target.discard()
            raise
    """

    def __init__(self, path: Path) -> None:
        """Name the final file; nothing is created before :meth:`open`."""
        self.path = Path(path)
        self.partial = partial_path(self.path)
        self._file: IO[bytes] | None = None

    def open(self) -> IO[bytes]:
        """Track and create (truncate) the partial file; its binary stream.

        Raises:
            OSError: the file cannot be created (nothing is left tracked).
        """
        partials.track(self.partial)  # removed by an interrupt from here on
        try:
            self._file = open(self.partial, "wb")  # noqa: SIM115 (closed in commit/discard)
        except BaseException:
            partials.untrack(self.partial)
            raise
        return self._file

    def commit(self, *, overwrite: bool = True) -> bool:
        """Flush, fsync and close the file, rename it to :attr:`path`, fsync the folder.

        Args:
            overwrite: replace an existing :attr:`path`; when false and it exists (it
                appeared while writing), nothing is renamed.

        Returns:
            ``True`` once renamed; ``False`` when :attr:`path` exists and ``overwrite`` is
            false (the partial file is still there: :meth:`discard` it).

        Raises:
            OSError: flushing, syncing or renaming failed (:meth:`discard` the file).
            RuntimeError: the file is not open (a programming error).
        """
        file = self._file
        if file is None:
            raise RuntimeError(f"{self.partial}: not open")
        file.flush()
        os.fsync(file.fileno())
        self._file = None
        file.close()
        if not overwrite and os.path.lexists(self.path):
            return False
        os.replace(self.partial, self.path)
        partials.untrack(self.partial)
        fsync_directory(self.path.parent)
        return True

    def discard(self) -> OSError | None:
        """Close (errors ignored: the data is thrown away) and remove the partial file.

        Returns:
            The removal error, if any (the file then stays tracked, for the interrupt
            handler); ``None`` when removed or already gone. Calling it again is harmless.
        """
        file, self._file = self._file, None
        if file is not None:
            # Closing flushes the buffer, which fails again on a full disk: the file is
            # being thrown away, so that error carries no information.
            with contextlib.suppress(OSError):
                file.close()
        try:
            self.partial.unlink()
        except FileNotFoundError:
            pass
        except OSError as err:
            return err
        partials.untrack(self.partial)
        return None


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` (``str``: UTF-8) to ``path`` through :class:`AtomicFile`.

    Raises:
        OSError: the file cannot be written; no partial file is left.
    """
    payload = data.encode("utf-8") if isinstance(data, str) else data
    target = AtomicFile(path)
    stream = target.open()
    try:
        stream.write(payload)
        target.commit()
    except BaseException:  # also an interrupt: no partial file outlives it
        target.discard()
        raise


def sync_path(path: Path) -> None:
    """fsync a file, or every file and folder of a directory tree (a rosbag2 bag).

    Raises:
        OSError: a file cannot be opened or synced.
    """
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        for root, _dirs, files in os.walk(path):
            for name in files:
                _fsync_file(Path(root) / name)
            fsync_directory(Path(root))
    else:
        _fsync_file(path)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_directory(directory: Path) -> None:
    """Make a rename in ``directory`` durable (best effort: some file systems refuse
    fsync on a directory, and the data itself is synced already)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # EINVAL on file systems without directory fsync
    finally:
        os.close(fd)
