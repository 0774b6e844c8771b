"""User-space instructions retired by the calling thread (Linux ``perf_event_open``).

A count that the machine's load does not move, unlike wall or CPU time: two runs of the
same work at load 1 and load 6 retire the same instructions. Used by ``scale.py`` for
the main thread's work per image over a log.
"""

from __future__ import annotations

import ctypes
import os
import struct

__all__ = ["ThreadInstructions"]

_SYS_PERF_EVENT_OPEN = {"x86_64": 298, "aarch64": 241}
_PERF_TYPE_HARDWARE, _PERF_COUNT_HW_INSTRUCTIONS = 0, 1
_EXCLUDE_KERNEL, _EXCLUDE_HV = 1 << 5, 1 << 6
_ATTR_SIZE = 64  # PERF_ATTR_SIZE_VER0


class ThreadInstructions:
    """A counter of the calling thread's user-space instructions.

    Raises:
        OSError: the kernel refuses (``perf_event_paranoid``, a container, no PMU) or the
            machine is not x86_64 / aarch64 Linux.
    """

    def __init__(self) -> None:
        number = _SYS_PERF_EVENT_OPEN.get(os.uname().machine)
        if number is None:
            raise OSError(f"perf_event_open: unknown on {os.uname().machine}")
        attr = struct.pack(
            "<IIQQQQQ",
            _PERF_TYPE_HARDWARE,
            _ATTR_SIZE,
            _PERF_COUNT_HW_INSTRUCTIONS,
            0,
            0,
            0,
            _EXCLUDE_KERNEL | _EXCLUDE_HV,
        ).ljust(_ATTR_SIZE, b"\0")
        libc = ctypes.CDLL(None, use_errno=True)
        libc.syscall.restype = ctypes.c_long
        buf = ctypes.create_string_buffer(attr, _ATTR_SIZE)
        fd = libc.syscall(number, buf, 0, -1, -1, 0)  # this thread, any CPU, no group
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"perf_event_open: {os.strerror(err)}")
        self._fd = int(fd)

    def read(self) -> int:
        """Instructions retired by the thread since the counter was made."""
        value: int = struct.unpack("<Q", os.read(self._fd, 8))[0]
        return value

    def close(self) -> None:
        """Release the counter."""
        os.close(self._fd)
