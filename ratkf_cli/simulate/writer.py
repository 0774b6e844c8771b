"""Write logs through the real writers, atomically.

Formats (:data:`FORMATS`):

- ``mcap``: one bare MCAP file, profile ``ros2``, schemas ``ros2msg`` (rosbags'
  ``generate_msgdef``), messages ``cdr`` (rosbags' ``serialize_cdr``), zstd chunks, written with
  ``mcap.writer.Writer``.
- ``rosbag2-mcap`` / ``db3``: a rosbag2 directory (``metadata.yaml`` + one storage file) written
  with ``rosbags.rosbag2.Writer``, storage ``mcap`` or ``sqlite3``.

- ``bag``: a ROS 1 bag (:mod:`ratkf_cli.simulate.ros1_sink`, ``rosbags.rosbag1.Writer``).
- ``mcap-protobuf``: a bare MCAP with Foxglove protobuf schemas
  (:mod:`ratkf_cli.simulate.protobuf_sink`).

Sinks receive typestore message *objects*, not bytes, and serialise (or convert) them
themselves, so nothing upstream depends on the format.

Nothing is visible at the target until the log is complete: a file is written to
``OUT.partial`` and renamed; a directory is built inside a hidden ``.OUT.partial/`` sibling
and moved into place.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from io import StringIO
from pathlib import Path
from typing import IO, Any, Protocol

from mcap.exceptions import McapError
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, WriterError
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from ruamel.yaml import YAML

from ratkf_cli import __version__, atomic, partials
from ratkf_cli.errors import LogWriteError
from ratkf_cli.simulate.messages import TYPESTORE
from ratkf_cli.simulate.protobuf_sink import ProtobufMcapSink
from ratkf_cli.simulate.ros1_sink import Rosbag1Sink

__all__ = [
    "FORMATS",
    "LATCHED_QOS",
    "LogFormat",
    "LogSink",
    "McapSink",
    "Rosbag2Sink",
    "check_target",
    "open_log_writer",
    "write_text_atomically",
]

#: QoS of latched topics (``/tf_static``): keep last 1, reliable, transient local.
LATCHED_QOS = Qos(
    history=QosHistory.KEEP_LAST,
    depth=1,
    reliability=QosReliability.RELIABLE,
    durability=QosDurability.TRANSIENT_LOCAL,
    deadline=QosTime(0, 0),
    lifespan=QosTime(0, 0),
    liveliness=QosLiveliness.AUTOMATIC,
    liveliness_lease_duration=QosTime(0, 0),
    avoid_ros_namespace_conventions=False,
)

_MCAP_CHUNK_BYTES = 1 << 20


class LogSink(Protocol):
    """A log being written: topics are declared once, then messages in log-time order."""

    def add_topic(self, topic: str, msgtype: str, *, latched: bool = False) -> int:
        """Declare ``topic`` of ROS 2 type ``msgtype``; returns the id for :meth:`write`."""
        ...

    def write(self, topic_id: int, log_time_ns: int, message: Any) -> None:
        """Append one message (a :data:`TYPESTORE` object) with its log time, ns."""
        ...

    def close(self) -> None:
        """Finish the log (summary, index, metadata)."""
        ...

    def abort(self) -> None:
        """Release resources after a failure (the partial output is removed by the caller)."""
        ...


def _qos_yaml(qos: list[Qos]) -> str:
    """``offered_qos_profiles`` as rosbag2 stores it (YAML, version 9 layout)."""
    stream = StringIO()
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    yaml.dump(dump_qos_v9(qos), stream)
    return stream.getvalue().strip()


class McapSink:
    """Bare MCAP (ros2 profile) through ``mcap.writer.Writer``.

    Args:
        path: file to create.
        metadata: ``{name: {key: value}}`` MCAP metadata records (strings only; callers keep
            them free of wall-clock times so output stays reproducible).
    """

    def __init__(self, path: Path, metadata: dict[str, dict[str, str]] | None = None) -> None:
        self._stream: IO[bytes] = path.open("xb")
        self._writer = McapWriter(
            self._stream, chunk_size=_MCAP_CHUNK_BYTES, compression=CompressionType.ZSTD
        )
        self._writer.start(profile="ros2", library=f"ratkf {__version__} simulate")
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, data)
        self._schemas: dict[str, int] = {}
        self._channels: list[tuple[int, str, int]] = []  # (channel id, msgtype, sequence)

    def add_topic(self, topic: str, msgtype: str, *, latched: bool = False) -> int:
        """See :meth:`LogSink.add_topic`."""
        if msgtype not in self._schemas:
            msgdef, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding="ros2msg", data=msgdef.encode()
            )
        meta = {"offered_qos_profiles": _qos_yaml([LATCHED_QOS])} if latched else {}
        cid = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[msgtype], metadata=meta
        )
        self._channels.append((cid, msgtype, 0))
        return len(self._channels) - 1

    def write(self, topic_id: int, log_time_ns: int, message: Any) -> None:
        """See :meth:`LogSink.write` (publish time = log time)."""
        cid, msgtype, seq = self._channels[topic_id]
        data = TYPESTORE.serialize_cdr(message, msgtype)
        self._writer.add_message(
            channel_id=cid,
            log_time=log_time_ns,
            data=bytes(data),
            publish_time=log_time_ns,
            sequence=seq,
        )
        self._channels[topic_id] = (cid, msgtype, seq + 1)

    def close(self) -> None:
        """See :meth:`LogSink.close`."""
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._stream.close()

    def abort(self) -> None:
        """See :meth:`LogSink.abort`."""
        self._stream.close()


class Rosbag2Sink:
    """A rosbag2 directory through ``rosbags.rosbag2.Writer`` (format version 9).

    Args:
        path: bag directory to create (must not exist).
        storage: ``StoragePlugin.MCAP`` or ``StoragePlugin.SQLITE3``.
        metadata: flattened into ``custom_data`` of ``metadata.yaml`` as ``name.key``.
    """

    def __init__(
        self, path: Path, storage: StoragePlugin, metadata: dict[str, dict[str, str]] | None = None
    ) -> None:
        self._writer = Rosbag2Writer(path, version=9, storage_plugin=storage)
        for name, data in (metadata or {}).items():
            for key, value in data.items():
                self._writer.set_custom_data(f"{name}.{key}", value)
        self._writer.open()
        self._connections: list[tuple[Any, str]] = []

    def add_topic(self, topic: str, msgtype: str, *, latched: bool = False) -> int:
        """See :meth:`LogSink.add_topic`."""
        conn = self._writer.add_connection(
            topic,
            msgtype,
            typestore=TYPESTORE,
            serialization_format="cdr",
            offered_qos_profiles=[LATCHED_QOS] if latched else [],
        )
        self._connections.append((conn, msgtype))
        return len(self._connections) - 1

    def write(self, topic_id: int, log_time_ns: int, message: Any) -> None:
        """See :meth:`LogSink.write`."""
        conn, msgtype = self._connections[topic_id]
        self._writer.write(conn, log_time_ns, TYPESTORE.serialize_cdr(message, msgtype))

    def close(self) -> None:
        """See :meth:`LogSink.close`."""
        self._writer.close()

    def abort(self) -> None:
        """See :meth:`LogSink.abort`."""
        if self._writer.storage is not None:
            with contextlib.suppress(Exception):
                self._writer.close()


@dataclass(frozen=True, slots=True)
class LogFormat:
    """One output format.

    Attributes:
        name: ``--format`` value.
        is_directory: the log is a directory (rosbag2), not a single file.
        open: ``(path, metadata) -> LogSink`` creating the log at ``path``.
        description: one line for ``--help`` and summaries.
    """

    name: str
    is_directory: bool
    open: Callable[[Path, dict[str, dict[str, str]]], LogSink]
    description: str


FORMATS: dict[str, LogFormat] = {
    "mcap": LogFormat("mcap", False, McapSink, "bare MCAP file, ros2 profile, CDR, zstd"),
    "rosbag2-mcap": LogFormat(
        "rosbag2-mcap",
        True,
        lambda p, m: Rosbag2Sink(p, StoragePlugin.MCAP, m),
        "rosbag2 directory with MCAP storage",
    ),
    "db3": LogFormat(
        "db3",
        True,
        lambda p, m: Rosbag2Sink(p, StoragePlugin.SQLITE3, m),
        "rosbag2 directory with sqlite3 storage",
    ),
    "bag": LogFormat("bag", False, Rosbag1Sink, "ROS 1 bag file (Noetic definitions)"),
    "mcap-protobuf": LogFormat(
        "mcap-protobuf",
        False,
        ProtobufMcapSink,
        "bare MCAP file, Foxglove protobuf schemas (odometry as PoseInFrame)",
    ),
}


def _is_rosbag2_dir(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def check_target(path: Path, *, overwrite: bool) -> None:
    """Raise :class:`LogWriteError` unless ``path`` may be (re)written.

    An existing target needs ``overwrite``; even then only a file or a rosbag2 directory
    (one with ``metadata.yaml``) is replaced, never another directory.
    """
    if not path.exists() and not path.is_symlink():
        if not path.parent.is_dir():
            raise LogWriteError(f"{path}: directory {str(path.parent)!r} does not exist")
        return
    if not overwrite:
        raise LogWriteError(f"{path}: already exists (use --force to overwrite)")
    if path.is_dir() and not _is_rosbag2_dir(path):
        raise LogWriteError(f"{path}: is a directory but not a rosbag2 bag; not replacing it")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _replace(src: Path, dst: Path) -> None:
    """Move ``src`` onto ``dst``, replacing a file or a (checked) directory."""
    if dst.is_dir() and not dst.is_symlink():
        old = dst.with_name(f".{dst.name}.old")
        _remove(old)
        os.replace(dst, old)
        os.replace(src, dst)
        shutil.rmtree(old)
    else:
        os.replace(src, dst)


@contextlib.contextmanager
def open_log_writer(
    path: Path, fmt: str, *, overwrite: bool, metadata: dict[str, dict[str, str]] | None = None
) -> Iterator[LogSink]:
    """Create a log of format ``fmt`` that appears at ``path`` only when the block succeeds.

    Args:
        path: the final log (file or bag directory).
        fmt: key of :data:`FORMATS`.
        overwrite: replace an existing log (see :func:`check_target`).
        metadata: passed to the sink (MCAP metadata records / rosbag2 ``custom_data``).

    Raises:
        LogWriteError: existing target, missing directory, or an I/O or writer failure.
    """
    if fmt not in FORMATS:
        raise LogWriteError(f"{path}: unknown format {fmt!r} (known: {', '.join(FORMATS)})")
    spec = FORMATS[fmt]
    check_target(path, overwrite=overwrite)
    if spec.is_directory:
        staging = path.with_name(f".{path.name}.partial")
        tmp = staging / path.name
    else:
        staging = atomic.partial_path(path)
        tmp = staging
    partials.track(staging)  # removed by an interrupt from here on
    try:
        _remove(staging)
        if spec.is_directory:
            staging.mkdir()
        sink = spec.open(tmp, metadata or {})
    except BaseException as err:
        with contextlib.suppress(OSError):
            _remove(staging)
        partials.untrack(staging)
        if isinstance(err, (OSError, WriterError, McapError)):
            raise LogWriteError(f"{path}: cannot create {spec.name} log: {err}") from err
        raise
    try:
        yield sink
        sink.close()
        atomic.sync_path(tmp)
        _replace(tmp, path)
        atomic.fsync_directory(path.parent)
        if spec.is_directory:
            staging.rmdir()
        partials.untrack(staging)
    except BaseException as err:
        sink.abort()
        with contextlib.suppress(OSError):
            _remove(staging)
        partials.untrack(staging)
        if isinstance(err, (OSError, WriterError, McapError)):
            raise LogWriteError(f"{path}: writing the {spec.name} log failed: {err}") from err
        raise


def write_text_atomically(path: Path, text: str, *, overwrite: bool) -> None:
    """Write ``text`` (UTF-8) to ``path`` through ``path.partial`` and a rename.

    Raises:
        LogWriteError: ``path`` exists without ``overwrite``, or an I/O failure.
    """
    if path.exists() and not overwrite:
        raise LogWriteError(f"{path}: already exists (use --force to overwrite)")
    try:
        atomic.write_atomic(path, text)
    except OSError as err:
        raise LogWriteError(f"{path}: cannot write: {err}") from err
