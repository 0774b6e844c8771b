"""One entry point, :func:`open_log`, over the log containers rosbags can read."""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection, ConnectionExtRosbag1
from rosbags.typesys import Stores, get_typestore

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.records import RawMessage, TopicInfo

__all__ = ["DEFAULT_TYPESTORE", "Log", "open_log"]

#: Typestore used for rosbag2 logs that carry no message definitions (before ROS 2 Iron).
DEFAULT_TYPESTORE = Stores.ROS2_HUMBLE


def _check_path(path: Path) -> None:
    if not path.exists():
        raise LogReadError(f"{path}: no such file or directory")
    if path.is_dir():
        if not (path / "metadata.yaml").exists():
            raise LogReadError(f"{path}: not a rosbag2 directory (no metadata.yaml)")
        return
    if path.stat().st_size == 0:
        raise LogReadError(f"{path}: empty file")
    try:
        with path.open("rb") as f:
            f.read(1)
    except OSError as err:
        raise LogReadError(f"{path}: cannot read: {err.strerror}") from err


class Log:
    """An open log: topics, raw messages in log-time order, and decoding.

    Use :func:`open_log` to make one. Messages are streamed, never loaded whole.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        _check_path(path)
        self._reader = AnyReader([path])
        try:
            try:
                self._reader.open()
            except AnyReaderError as err:
                if "no type definitions" not in str(err):
                    raise
                warnings.warn(
                    f"{path}: no message definitions stored; using the default "
                    f"{DEFAULT_TYPESTORE.value} typestore",
                    stacklevel=2,
                )
                self._reader = AnyReader([path], default_typestore=get_typestore(DEFAULT_TYPESTORE))
                self._reader.open()
        except AnyReaderError as err:
            raise LogReadError(f"{path}: cannot open log: {err}") from err
        except (OSError, ValueError, KeyError) as err:
            raise LogReadError(f"{path}: cannot open log: {err}") from err
        self._by_topic: dict[str, list[Connection]] = {}
        for conn in self._reader.connections:
            self._by_topic.setdefault(conn.topic, []).append(conn)

    # -- context manager ------------------------------------------------------------------
    def __enter__(self) -> Log:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Release the underlying files."""
        self._reader.close()

    # -- metadata -------------------------------------------------------------------------
    @property
    def container(self) -> str:
        """``rosbag1``, ``rosbag2`` or ``mcap`` (bare file)."""
        if not self._reader.is2:
            return "rosbag1"
        return "rosbag2" if self.path.is_dir() else self.path.suffix.lstrip(".") or "rosbag2"

    @property
    def start_ns(self) -> int:
        """Log time of the first message, ns (0 for an empty log)."""
        return int(self._reader.start_time) if self.message_count else 0

    @property
    def end_ns(self) -> int:
        """Log time of the last message, ns (0 for an empty log)."""
        return int(self._reader.end_time) if self.message_count else 0

    @property
    def message_count(self) -> int:
        """Number of messages in the log."""
        return int(self._reader.message_count)

    def topics(self) -> list[TopicInfo]:
        """Every topic with its type, message count and serialisation, sorted by name."""
        out = []
        for topic, conns in sorted(self._by_topic.items()):
            out.append(
                TopicInfo(
                    topic=topic,
                    msgtype=conns[0].msgtype,
                    count=sum(c.msgcount for c in conns),
                    serialization=_serialization(conns[0]),
                )
            )
        return out

    def schema_text(self, msgtype: str) -> str:
        """The ROS 2 ``.msg`` text of ``msgtype`` with its dependencies (ros2msg schema)."""
        try:
            return str(self._reader.typestore.generate_msgdef(msgtype, ros_version=2)[0])
        except Exception as err:  # rosbags raises several types for unknown types
            raise LogReadError(f"{self.path}: no definition for type {msgtype!r}: {err}") from err

    # -- messages -------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Stream raw messages in log-time order.

        Args:
            topics: restrict to these topics; ``None`` for every topic.
        """
        if topics is None:
            conns = list(self._reader.connections)
        else:
            conns = [c for t in topics for c in self._by_topic.get(t, [])]
        if not conns:
            return
        last_ns = 0
        try:
            for conn, log_time_ns, data in self._reader.messages(connections=conns):
                last_ns = int(log_time_ns)
                yield RawMessage(
                    topic=conn.topic,
                    msgtype=conn.msgtype,
                    log_time_ns=last_ns,
                    data=bytes(data),
                    serialization=_serialization(conn),
                )
        except (AnyReaderError, OSError, ValueError, KeyError, EOFError) as err:
            raise LogReadError(
                f"{self.path}: cannot read messages after log time {last_ns} ns: {err}"
            ) from err
        except Exception as err:
            if type(err).__module__.startswith(("rosbags", "mcap", "zstandard", "lz4")):
                raise LogReadError(
                    f"{self.path}: cannot read messages after log time {last_ns} ns: {err}"
                ) from err
            raise

    def decode(self, msg: RawMessage) -> Any:
        """Deserialise a raw message to a rosbags message object.

        Raises:
            LogReadError: the bytes do not decode as ``msg.msgtype``.
        """
        try:
            return self._reader.deserialize(msg.data, msg.msgtype)
        except Exception as err:
            raise LogReadError(
                f"{self.path}: topic {msg.topic} at {msg.log_time_ns} ns: cannot decode "
                f"{msg.msgtype}: {err}"
            ) from err

    def to_cdr(self, msg: RawMessage) -> bytes:
        """The message as ROS 2 CDR bytes (converted from ROS 1 when needed)."""
        if msg.serialization == "cdr":
            return msg.data
        try:
            return bytes(self._reader.typestore.ros1_to_cdr(msg.data, msg.msgtype))
        except Exception as err:
            raise LogReadError(
                f"{self.path}: topic {msg.topic} at {msg.log_time_ns} ns: cannot convert "
                f"{msg.msgtype} to CDR: {err}"
            ) from err


def _serialization(conn: Connection) -> str:
    return "ros1" if isinstance(conn.ext, ConnectionExtRosbag1) else "cdr"


def open_log(path: str | Path) -> Log:
    """Open a log for reading.

    Args:
        path: a ROS 1 ``.bag``, a rosbag2 directory (sqlite3 or MCAP storage), a bare
            ``.mcap`` (ros2 profile) or a bare ``.db3``.

    Returns:
        An open :class:`Log` (a context manager).

    Raises:
        LogReadError: missing, empty, unreadable or unsupported file, naming the path.
    """
    return Log(Path(path))
