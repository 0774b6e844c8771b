"""Backend over ``rosbags.highlevel.AnyReader``: ROS 1 bags, rosbag2 directories, bare
``.db3`` and ros2-profile CDR MCAP files.

Metadata records and attachments, which AnyReader does not give, are read with the
``mcap`` reader from the MCAP file itself or from each ``.mcap`` storage file a rosbag2
directory's ``metadata.yaml`` lists; ROS 1 bags and sqlite3 storage have none.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from io import StringIO
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection, ConnectionExtRosbag1, ConnectionExtRosbag2
from rosbags.typesys import Stores, get_typestore

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.backend import (
    Ros1ToCdr,
    is_damaged_input_error,
    read_failure,
    ros1_type_name,
)
from ratkf_cli.logio.mcap_records import iter_attachment_infos, iter_attachments, read_metadata
from ratkf_cli.logio.records import (
    AttachmentInfo,
    AttachmentRecord,
    ChannelInfo,
    Loss,
    MetadataRecord,
    RawMessage,
)
from ratkf_cli.logio.rosbag2_storage import read_storage

__all__ = ["DEFAULT_TYPESTORE", "RosbagsBackend"]

#: Typestore used for rosbag2 logs that carry no message definitions (before ROS 2 Iron).
DEFAULT_TYPESTORE = Stores.ROS2_HUMBLE


def _open_error(path: Path, err: Exception) -> LogReadError:
    text = str(err)
    if "not indexed" in text:
        return LogReadError(
            f"{path}: ROS 1 bag is not indexed (recording interrupted?); "
            f"run 'rosbag reindex {path.name}' first"
        )
    if "index looks damaged" in text:
        return LogReadError(
            f"{path}: ROS 1 bag index is damaged or the file is truncated ({text}); "
            f"'rosbag reindex {path.name}' rebuilds it from the readable chunks"
        )
    return LogReadError(f"{path}: cannot open log: {text}")


class RosbagsBackend:
    """A log read through rosbags' AnyReader (see :class:`LogBackend`)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._warnings: list[str] = []
        try:
            self._reader = AnyReader([path])
            try:
                self._reader.open()
            except AnyReaderError as err:
                if "no type definitions" not in str(err):
                    raise
                self._warnings.append(
                    f"{path}: no message definitions stored (rosbag2 before Iron); using the "
                    f"default {DEFAULT_TYPESTORE.value} typestore"
                )
                self._reader = AnyReader([path], default_typestore=get_typestore(DEFAULT_TYPESTORE))
                self._reader.open()
        except Exception as err:
            if not is_damaged_input_error(err):
                raise
            raise _open_error(path, err) from err
        self._by_topic: dict[str, list[Connection]] = {}
        self._ros1: Ros1ToCdr | None = None
        for conn in self._reader.connections:
            self._by_topic.setdefault(conn.topic, []).append(conn)
            if isinstance(conn.ext, ConnectionExtRosbag1) and conn.msgdef is not None:
                if self._ros1 is None:
                    self._ros1 = Ros1ToCdr()
                try:
                    self._ros1.add_definition(conn.msgtype, conn.msgdef.data)
                except Exception as err:  # rosbags raises several types for bad definitions
                    self._warnings.append(
                        f"{path}: topic {conn.topic}: definition of {conn.msgtype} does not "
                        f"convert to ROS 2: {err}"
                    )
        try:
            self._mcap_files = self._storage_mcap_files()
        except BaseException:
            self._reader.close()
            raise

    def _storage_mcap_files(self) -> list[Path]:
        """The MCAP files holding this log's metadata records and attachments."""
        if not self._reader.is2:
            return []
        if not self.path.is_dir():
            return [self.path] if self.path.suffix == ".mcap" else []
        storage = read_storage(self.path)
        if storage.identifier != "mcap":
            return []
        compressed = [f.name for f in storage.files if f.suffix != ".mcap"]
        if compressed:
            self._warnings.append(
                f"{self.path}: metadata records and attachments of compressed storage files "
                f"are not read ({', '.join(compressed)})"
            )
        return [f for f in storage.files if f.suffix == ".mcap"]

    @property
    def mcap_files(self) -> tuple[Path, ...]:
        """The MCAP files of this log: the file itself, or a rosbag2 directory's ``.mcap``
        storage files (none for ROS 1 bags and sqlite3 storage)."""
        return tuple(self._mcap_files)

    def close(self) -> None:
        """Release the underlying files."""
        self._reader.close()

    # -- metadata -------------------------------------------------------------------------
    @property
    def container(self) -> str:
        """``rosbag1``, ``rosbag2`` or ``mcap``/``db3`` (bare file)."""
        if not self._reader.is2:
            return "rosbag1"
        return "rosbag2" if self.path.is_dir() else self.path.suffix.lstrip(".") or "rosbag2"

    @property
    def profile(self) -> str:
        """``ros1`` or ``ros2``."""
        return "ros2" if self._reader.is2 else "ros1"

    @property
    def warnings(self) -> tuple[str, ...]:
        """See :attr:`LogBackend.warnings`."""
        return tuple(self._warnings)

    @property
    def losses(self) -> tuple[Loss, ...]:
        """None: a file read whole (damage is an error, not a loss)."""
        return ()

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

    def channels(self) -> list[ChannelInfo]:
        """Every connection with its definition as stored (generated when not stored)."""
        out = []
        for conn in self._reader.connections:
            is1 = isinstance(conn.ext, ConnectionExtRosbag1)
            text = conn.msgdef.data if conn.msgdef is not None else ""
            encoding = "ros1msg" if is1 else "ros2msg"
            if not is1 and conn.msgdef is not None and conn.msgdef.format.name == "IDL":
                encoding = "ros2idl"
            if not text:
                text = self.schema_text(conn.msgtype)
                encoding = "ros2msg"
            metadata: dict[str, str] = {}
            if isinstance(conn.ext, ConnectionExtRosbag1):
                metadata = {
                    "callerid": str(conn.ext.callerid or ""),
                    "latching": str(int(conn.ext.latching or 0)),
                    "md5sum": str(conn.digest),
                }
            elif isinstance(conn.ext, ConnectionExtRosbag2) and conn.ext.offered_qos_profiles:
                metadata = {"offered_qos_profiles": _qos_yaml(conn.ext.offered_qos_profiles)}
            out.append(
                ChannelInfo(
                    channel_id=conn.id,
                    topic=conn.topic,
                    msgtype=conn.msgtype,
                    schema_name=ros1_type_name(conn.msgtype) if is1 else conn.msgtype,
                    schema_encoding=encoding,
                    schema_data=text.encode("utf-8"),
                    message_encoding=_serialization(conn),
                    metadata=metadata,
                    count=int(conn.msgcount),
                )
            )
        return out

    def metadata_records(self) -> list[MetadataRecord]:
        """The MCAP metadata records, in file order, storage file by storage file
        (``[]`` for ROS 1 bags and sqlite3 storage).

        Raises:
            LogReadError: a record cannot be read.
        """
        return [record for path in self._mcap_files for record in read_metadata(path)]

    def attachments(self) -> Iterator[AttachmentRecord]:
        """Stream the MCAP attachments, in file order, storage file by storage file
        (none for ROS 1 bags and sqlite3 storage).

        Raises:
            LogReadError: an attachment cannot be read.
        """
        for path in self._mcap_files:
            yield from iter_attachments(path)

    def attachment_infos(self) -> Iterator[AttachmentInfo]:
        """:meth:`attachments` without the bytes (each storage file's attachment index
        when complete).

        Raises:
            LogReadError: an attachment cannot be read.
        """
        for path in self._mcap_files:
            yield from iter_attachment_infos(path)

    def schema_text(self, msgtype: str) -> str:
        """The ROS 2 ``.msg`` text of ``msgtype`` with its dependencies (ros2msg schema);
        for a ROS 1 bag, the ROS 2 definition :meth:`to_cdr` converts into."""
        try:
            if self._ros1 is not None:
                return self._ros1.schema_text(msgtype)
            return str(self._reader.typestore.generate_msgdef(msgtype, ros_version=2)[0])
        except Exception as err:  # rosbags raises several types for unknown types
            raise LogReadError(f"{self.path}: no definition for type {msgtype!r}: {err}") from err

    # -- messages -------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Stream raw messages in log-time order (``topics``: restrict to these)."""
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
                    channel_id=conn.id,
                )
        except Exception as err:
            if not is_damaged_input_error(err):
                raise
            raise read_failure(self.path, last_ns, err) from err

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
            if self._ros1 is None:
                raise LogReadError("no ROS 1 definitions")
            return self._ros1.convert(msg.data, msg.msgtype)
        except Exception as err:
            raise LogReadError(
                f"{self.path}: topic {msg.topic} at {msg.log_time_ns} ns: cannot convert "
                f"{msg.msgtype} to CDR: {err}"
            ) from err


def _serialization(conn: Connection) -> str:
    return "ros1" if isinstance(conn.ext, ConnectionExtRosbag1) else "cdr"


def _qos_yaml(qos: list[Any]) -> str:
    """``offered_qos_profiles`` as rosbag2 and MCAP channels store it (YAML)."""
    from rosbags.rosbag2.metadata import dump_qos_v9
    from ruamel.yaml import YAML

    stream = StringIO()
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    yaml.dump(dump_qos_v9(qos), stream)
    return stream.getvalue().strip()
