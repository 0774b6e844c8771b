"""Fixed-size numpy records appended to an anonymous temporary file and read back in parts.

The storage under :class:`~ratkf_cli.output.landmark_spool.LandmarkSpool` (the retired
landmarks' rows for the final map) and :class:`~ratkf_cli.output.cloud_rows.CloudSpool`
(their cloud points for ``map_cloud``): page cache instead of the process's memory, the
bits of a record read back as they were appended.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

__all__ = ["RecordSpool"]


class RecordSpool:
    """An append-only file of ``dtype`` records (deleted by :meth:`close`, or when the
    process ends).

    Args:
        dtype: the record layout.
        name: what the records are, for the file's name and the error messages.
        directory: where the file lives (``None``: the system's temporary directory).

    Raises:
        OSError: the temporary file cannot be created.
    """

    def __init__(self, dtype: np.dtype, name: str, directory: Path | None = None) -> None:
        self.dtype = dtype
        self._name = name
        self._file: IO[bytes] | None = tempfile.TemporaryFile(  # noqa: SIM115 (close())
            prefix=f"ratkf-{name}-", dir=directory
        )
        self._records = 0

    def __len__(self) -> int:
        """Records appended so far."""
        return self._records

    def close(self) -> None:
        """Delete the file; calling it again does nothing, and it never raises: a failed
        flush of the file being deleted (a full disk) loses nothing, and the failure that
        matters was raised by the write it followed."""
        file, self._file = self._file, None
        if file is not None:
            with contextlib.suppress(OSError):
                file.close()

    def append(self, records: np.ndarray) -> None:
        """Append ``(n,)`` records of :attr:`dtype` at the end of the file.

        Raises:
            OSError: the write fails (e.g. a full disk).
        """
        if records.shape[0] == 0:
            return
        file = self._open()
        file.seek(0, 2)
        file.write(np.ascontiguousarray(records, dtype=self.dtype).tobytes())
        self._records += records.shape[0]

    def parts(self, count: int, size: int) -> Iterator[np.ndarray]:
        """The first ``count`` records in append order, in read-only arrays of at most
        ``size`` records (appending while iterating is allowed).

        Raises:
            OSError: the read fails.
        """
        itemsize = self.dtype.itemsize
        for start in range(0, count, size):
            n = min(size, count - start)
            file = self._open()
            file.seek(start * itemsize)
            data = file.read(n * itemsize)
            if len(data) != n * itemsize:
                raise OSError(f"{self._name} spool: short read at record {start}")
            yield np.frombuffer(data, dtype=self.dtype)

    def _open(self) -> IO[bytes]:
        if self._file is None:
            raise RuntimeError(f"{self._name} spool is closed")
        return self._file
