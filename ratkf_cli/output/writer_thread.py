"""One background thread that runs an object's calls in order (the MCAP writer's thread).

The mcap ``Writer`` compresses each chunk (zstd) inside ``add_message`` when the chunk is
full, and writes it to the file: tens of milliseconds during which the caller would wait.
:class:`WriterThread` runs those calls on a thread of their own, in the order they were
made, so the compression and the file writes overlap the tracker and the filters of the
next image (zstd and file I/O release the GIL).

Semantics a caller can rely on:

- Calls run one at a time, in submission order, on the one thread.
- :meth:`WriterThread.submit` returns at once; it blocks only while more than
  ``max_pending_bytes`` of submitted data wait (memory stays bounded). It wakes the
  thread only once ``wake_bytes`` of data have come in since the last wake-up: one
  wake-up per frame of output instead of one per message, each of which costs the
  caller a thread switch. :meth:`WriterThread.call` and :meth:`WriterThread.stop` always
  wake it, so nothing queued is left behind.
- :meth:`WriterThread.call` waits for everything before it and returns the call's result.
- The first exception raised by a call is kept; every later :meth:`submit` or
  :meth:`call` raises it in the caller's thread, and the calls still queued are dropped.
- :meth:`WriterThread.stop` drops what is still queued, waits for the running call and
  ends the thread (used when the output is thrown away).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["WriterThread"]

T = TypeVar("T")

#: default bound on the bytes of submitted calls not yet run
DEFAULT_MAX_PENDING_BYTES = 4 * 1024 * 1024
#: default bytes of submitted data after which :meth:`WriterThread.submit` wakes the thread
DEFAULT_WAKE_BYTES = 256 * 1024


class _Result:
    """The outcome of one :meth:`WriterThread.call`, filled in by the thread."""

    __slots__ = ("done", "error", "value")

    def __init__(self) -> None:
        self.done = False
        self.value: Any = None
        self.error: BaseException | None = None


_Job = tuple[Callable[..., Any], tuple[Any, ...], dict[str, Any], int, str, "_Result | None"]


class WriterThread:
    """Runs submitted calls in order on one daemon thread.

    Args:
        name: thread name (shown by debuggers and ``py-spy``).
        max_pending_bytes: :meth:`submit` blocks while the ``nbytes`` of queued calls add
            up to more than this, bytes.
        wake_bytes: :meth:`submit` wakes the thread once this many bytes have been
            submitted since the last wake-up (0: at every call), bytes.
    """

    def __init__(
        self,
        name: str = "ratkf-writer",
        max_pending_bytes: int = DEFAULT_MAX_PENDING_BYTES,
        wake_bytes: int = DEFAULT_WAKE_BYTES,
    ) -> None:
        if max_pending_bytes < 1:
            raise ValueError(f"max_pending_bytes must be positive, got {max_pending_bytes!r}")
        if wake_bytes < 0:
            raise ValueError(f"wake_bytes must not be negative, got {wake_bytes!r}")
        self._max_pending = max_pending_bytes
        self._wake_bytes = wake_bytes
        self._unannounced_bytes = 0  # submitted since the thread was last woken
        self._jobs: deque[_Job] = deque()
        self._pending_bytes = 0
        self._error: BaseException | None = None
        self._error_label = ""
        self._stopping = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def error(self) -> BaseException | None:
        """The first exception a call raised, or ``None``."""
        return self._error

    @property
    def error_label(self) -> str:
        """The ``label`` of the call that raised :attr:`error` (``""`` if none was given)."""
        return self._error_label

    def submit(
        self, fn: Callable[..., Any], *args: Any, nbytes: int = 0, label: str = "", **kwargs: Any
    ) -> None:
        """Queue ``fn(*args, **kwargs)`` and return at once.

        Args:
            fn: the call; its result is discarded.
            nbytes: size of the data it carries, bytes (counted against the bound).
            label: what the call is about, kept with its error (e.g. ``"/camera/image"``).

        Raises:
            BaseException: the exception an earlier call raised.
            RuntimeError: the thread was stopped.
        """
        with self._cond:
            while (
                self._pending_bytes > self._max_pending
                and self._error is None
                and not self._stopping
            ):
                self._wake()  # the thread may be waiting for a wake-up that is not due yet
                self._cond.wait()
            self._check_usable()
            self._jobs.append((fn, args, kwargs, nbytes, label, None))
            self._pending_bytes += nbytes
            self._unannounced_bytes += nbytes
            if self._unannounced_bytes >= self._wake_bytes:
                self._wake()

    def call(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run ``fn(*args, **kwargs)`` after every queued call and return its result.

        Raises:
            BaseException: the exception ``fn`` or an earlier call raised.
            RuntimeError: the thread was stopped.
        """
        result = _Result()
        with self._cond:
            self._check_usable()
            self._jobs.append((fn, args, kwargs, 0, "", result))
            self._wake()
            while not result.done:
                self._cond.wait()
        if result.error is not None:
            raise result.error
        return result.value  # type: ignore[no-any-return]

    def stop(self) -> None:
        """Drop the queued calls, wait for the running one and end the thread.

        Calling it again does nothing; :meth:`submit` and :meth:`call` then raise
        ``RuntimeError``.
        """
        with self._cond:
            self._stopping = True
            for *_, result in self._jobs:
                if result is not None:
                    result.error = RuntimeError("writer thread stopped")
                    result.done = True
            self._jobs.clear()
            self._pending_bytes = 0
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join()

    # -- internals ---------------------------------------------------------------------

    def _wake(self) -> None:
        """Wake the thread (and every waiting caller); lock held."""
        self._unannounced_bytes = 0
        self._cond.notify_all()

    def _check_usable(self) -> None:
        """Raise the kept error, or ``RuntimeError`` once stopped (lock held)."""
        if self._error is not None:
            raise self._error
        if self._stopping:
            raise RuntimeError("writer thread stopped")

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._jobs and not self._stopping:
                    self._cond.wait()
                if not self._jobs:
                    return  # stopping, nothing left
                fn, args, kwargs, nbytes, label, result = self._jobs.popleft()
            value: Any = None
            error: BaseException | None = None
            try:
                value = fn(*args, **kwargs)
            except BaseException as err:  # noqa: BLE001 (handed to the caller's thread)
                error = err
            with self._cond:
                self._pending_bytes -= nbytes
                if result is not None:
                    result.value, result.error, result.done = value, error, True
                if error is not None and self._error is None:
                    self._error, self._error_label = error, label
                if self._error is not None:
                    # what was queued after a failed call must not run: drop it, and
                    # fail the waiting calls with the first error
                    for *_, queued in self._jobs:
                        if queued is not None:
                            queued.error, queued.done = self._error, True
                    self._jobs.clear()
                    self._pending_bytes = 0
                self._cond.notify_all()
