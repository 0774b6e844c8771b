"""Backend over the ``mcap`` reader for bare MCAP files that rosbags cannot open:
profile ``ros1`` (``ros1msg`` schemas), protobuf and JSON (Foxglove schemas), or a mix.

ROS messages are decoded with a rosbags typestore built from each schema's own text, so
they come out as the same ROS 2 shaped objects the rosbags backend gives (ROS 1 fields
such as ``Header.seq`` and ``CameraInfo.K`` included). Protobuf messages are decoded with
``mcap-protobuf-support``; JSON messages become :class:`JsonMessage` objects with
attribute access.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.reader import SeekingReader, make_reader
from mcap.records import Channel, Schema
from mcap.stream_reader import StreamReader
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.backend import (
    Ros1ToCdr,
    is_damaged_input_error,
    read_failure,
    ros2_type_name,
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

__all__ = ["JsonMessage", "McapBackend", "is_plain_ros2_mcap"]

_ROS_SCHEMAS = ("ros1msg", "ros2msg", "ros2idl")


class JsonMessage:
    """A JSON-encoded message with attribute access (``msg.pose.position.x``).

    Attributes:
        __msgtype__: the schema name (e.g. ``foxglove.PoseInFrame``).
    """

    __slots__ = ("__msgtype__", "_data")

    def __init__(self, data: dict[str, Any], msgtype: str) -> None:
        self._data = data
        self.__msgtype__ = msgtype

    def __getattr__(self, name: str) -> Any:
        try:
            value = self._data[name]
        except KeyError:
            raise AttributeError(name) from None
        return _wrap(value, self.__msgtype__)

    def __repr__(self) -> str:
        return f"JsonMessage({self.__msgtype__!r}, {self._data!r})"


def _wrap(value: Any, msgtype: str) -> Any:
    if isinstance(value, dict):
        return JsonMessage(value, msgtype)
    if isinstance(value, list):
        return [_wrap(v, msgtype) for v in value]
    return value


def _msgtype(schema: Schema | None) -> str:
    if schema is None:
        return ""
    if schema.encoding == "ros1msg":
        return ros2_type_name(schema.name)
    return str(schema.name)


def is_plain_ros2_mcap(path: Path) -> bool:
    """True for an MCAP file that rosbags reads: profile ``ros2``, every channel CDR.

    Raises:
        LogReadError: not a readable MCAP file.
    """
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
    except (McapError, OSError, ValueError, EOFError) as err:
        raise LogReadError(f"{path}: cannot open MCAP: {err}") from err
    if header.profile != "ros2":
        return False
    if summary is None:
        return True  # rosbags' own reader gives its error for an unindexed file
    return all(ch.message_encoding == "cdr" for ch in summary.channels.values())


class McapBackend:
    """A bare MCAP file read with ``mcap`` (see :class:`LogBackend`)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._warnings: list[str] = []
        try:
            self._file: IO[bytes] = path.open("rb")
        except OSError as err:
            raise LogReadError(f"{path}: cannot read: {err.strerror}") from err
        try:
            self._reader: SeekingReader = make_reader(self._file)  # type: ignore[assignment]
            self._profile = str(self._reader.get_header().profile)
            summary = self._reader.get_summary()
            if summary is not None and summary.statistics is not None:
                self._schemas = dict(summary.schemas)
                self._channels = dict(summary.channels)
                stats = summary.statistics
                self._counts = dict(stats.channel_message_counts)
                self._count = int(stats.message_count)
                self._start = int(stats.message_start_time)
                self._end = int(stats.message_end_time)
            else:
                self._warnings.append(f"{path}: MCAP has no summary; scanned the whole file")
                self._scan()
        except Exception as err:
            self._file.close()
            if not is_damaged_input_error(err):
                raise
            raise LogReadError(f"{path}: cannot open MCAP: {err}") from err
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._stores: dict[int, Any] = {}
        self._ros1 = Ros1ToCdr()

    def _scan(self) -> None:
        """Schemas, channels, counts and time range of a file without a summary (one pass)."""
        from mcap.records import Message

        self._schemas, self._channels, self._counts = {}, {}, {}
        self._count, self._start, self._end = 0, 0, 0
        self._file.seek(0)
        for record in StreamReader(self._file, skip_magic=False).records:
            if isinstance(record, Schema):
                self._schemas[record.id] = record
            elif isinstance(record, Channel):
                self._channels[record.id] = record
            elif isinstance(record, Message):
                self._counts[record.channel_id] = self._counts.get(record.channel_id, 0) + 1
                t = int(record.log_time)
                self._start = t if self._count == 0 else min(self._start, t)
                self._end = max(self._end, t)
                self._count += 1
        self._file.seek(0)

    def close(self) -> None:
        """Release the file."""
        self._file.close()

    # -- metadata -------------------------------------------------------------------------
    @property
    def container(self) -> str:
        """``mcap``."""
        return "mcap"

    @property
    def profile(self) -> str:
        """The MCAP header profile (``ros1``, ``ros2`` or ``""``)."""
        return self._profile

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
        return self._start if self._count else 0

    @property
    def end_ns(self) -> int:
        """Log time of the last message, ns (0 for an empty log)."""
        return self._end if self._count else 0

    @property
    def message_count(self) -> int:
        """Number of messages."""
        return self._count

    def _schema(self, channel: Channel) -> Schema | None:
        return self._schemas.get(channel.schema_id)

    def channels(self) -> list[ChannelInfo]:
        """Every channel with its schema record as stored."""
        out = []
        for cid, ch in sorted(self._channels.items()):
            schema = self._schema(ch)
            out.append(
                ChannelInfo(
                    channel_id=cid,
                    topic=ch.topic,
                    msgtype=_msgtype(schema),
                    schema_name=schema.name if schema is not None else "",
                    schema_encoding=schema.encoding if schema is not None else "",
                    schema_data=bytes(schema.data) if schema is not None else b"",
                    message_encoding=ch.message_encoding,
                    metadata=dict(ch.metadata),
                    count=int(self._counts.get(cid, 0)),
                )
            )
        return out

    def metadata_records(self) -> list[MetadataRecord]:
        """The file's MCAP metadata records, in file order.

        Raises:
            LogReadError: a record cannot be read.
        """
        return read_metadata(self.path)

    def attachments(self) -> Iterator[AttachmentRecord]:
        """Stream the file's MCAP attachments, in file order.

        Raises:
            LogReadError: an attachment cannot be read.
        """
        return iter_attachments(self.path)

    def attachment_infos(self) -> Iterator[AttachmentInfo]:
        """:meth:`attachments` without the bytes, from the attachment index when complete.

        Raises:
            LogReadError: an attachment cannot be read.
        """
        return iter_attachment_infos(self.path)

    # -- decoding -------------------------------------------------------------------------
    def _store(self, schema: Schema) -> Any:
        """A rosbags typestore holding the types of one ROS schema."""
        store = self._stores.get(schema.id)
        if store is None:
            name = _msgtype(schema)
            try:
                text = bytes(schema.data).decode("utf-8")
                if schema.encoding == "ros2idl":
                    types = get_types_from_idl(text)
                else:
                    types = get_types_from_msg(text, name)
                store = get_typestore(Stores.EMPTY)
                store.register(types)
            except Exception as err:  # rosbags raises several types for bad definitions
                raise LogReadError(
                    f"{self.path}: schema {schema.name!r} ({schema.encoding}) does not parse: {err}"
                ) from err
            self._stores[schema.id] = store
        return store

    def _decoder(self, channel_id: int) -> Callable[[bytes], Any]:
        decoder = self._decoders.get(channel_id)
        if decoder is not None:
            return decoder
        ch = self._channels[channel_id]
        schema = self._schema(ch)
        enc = ch.message_encoding
        where = f"{self.path}: topic {ch.topic}"
        if enc in ("ros1", "cdr") and schema is not None and schema.encoding in _ROS_SCHEMAS:
            store, name = self._store(schema), _msgtype(schema)
            if enc == "ros1":
                decoder = lambda data: store.deserialize_ros1(data, name)  # noqa: E731
            else:
                decoder = lambda data: store.deserialize_cdr(data, name)  # noqa: E731
        elif enc == "protobuf" and schema is not None and schema.encoding == "protobuf":
            try:
                from mcap_protobuf.decoder import DecoderFactory
            except ImportError as err:  # pragma: no cover - a declared dependency
                raise LogReadError(f"{where}: protobuf needs mcap-protobuf-support") from err
            try:
                made = DecoderFactory().decoder_for(enc, schema)
            except Exception as err:  # protobuf raises TypeError/KeyError on bad descriptors
                raise LogReadError(
                    f"{where}: protobuf schema {schema.name!r} does not load: {err}"
                ) from err
            if made is None:  # pragma: no cover - checked above
                raise LogReadError(f"{where}: no protobuf decoder for {schema.name!r}")
            decoder = made
        elif enc == "json":
            name = _msgtype(schema)
            decoder = lambda data: _wrap(json.loads(data), name)  # noqa: E731
        else:
            raise LogReadError(
                f"{where}: cannot decode message encoding {enc!r} with schema encoding "
                f"{schema.encoding if schema is not None else 'none'!r}"
            )
        self._decoders[channel_id] = decoder
        return decoder

    def decode(self, msg: RawMessage) -> Any:
        """Decode a raw message (rosbags object, protobuf message or :class:`JsonMessage`).

        Raises:
            LogReadError: the bytes do not decode with the channel's schema.
        """
        decoder = self._decoder(msg.channel_id)
        try:
            return decoder(msg.data)
        except Exception as err:
            raise LogReadError(
                f"{self.path}: topic {msg.topic} at {msg.log_time_ns} ns: cannot decode "
                f"{msg.msgtype or msg.serialization}: {err}"
            ) from err

    def to_cdr(self, msg: RawMessage) -> bytes:
        """ROS 2 CDR bytes of a ROS message (ROS 1 converted with rosbags' ``ros1_to_cdr``).

        Raises:
            LogReadError: not a ROS message, or the conversion fails.
        """
        if msg.serialization == "cdr":
            return msg.data
        schema = self._schema(self._channels[msg.channel_id])
        if msg.serialization != "ros1" or schema is None:
            raise LogReadError(
                f"{self.path}: topic {msg.topic}: {msg.serialization} messages have no CDR form"
            )
        try:
            self._ros1.add_definition(msg.msgtype, bytes(schema.data).decode("utf-8"))
            return self._ros1.convert(msg.data, msg.msgtype)
        except Exception as err:
            raise LogReadError(
                f"{self.path}: topic {msg.topic} at {msg.log_time_ns} ns: cannot convert "
                f"{msg.msgtype} to CDR: {err}"
            ) from err

    def schema_text(self, msgtype: str) -> str:
        """The ROS 2 ``.msg`` text of a ROS type stored in this file."""
        for ch in self._channels.values():
            schema = self._schema(ch)
            if (
                schema is not None
                and schema.encoding in _ROS_SCHEMAS
                and _msgtype(schema) == msgtype
            ):
                if schema.encoding == "ros1msg":  # the ROS 2 definition to_cdr converts into
                    try:
                        self._ros1.add_definition(msgtype, bytes(schema.data).decode("utf-8"))
                        return self._ros1.schema_text(msgtype)
                    except Exception as err:  # rosbags raises several types
                        raise LogReadError(
                            f"{self.path}: ros1msg schema of {msgtype!r} does not convert: {err}"
                        ) from err
                return str(self._store(schema).generate_msgdef(msgtype, ros_version=2)[0])
        raise LogReadError(f"{self.path}: no ROS definition for type {msgtype!r}")

    # -- messages -------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Stream raw messages in log-time order (``topics``: restrict to these)."""
        wanted = None if topics is None else set(topics)
        if wanted is not None and not any(ch.topic in wanted for ch in self._channels.values()):
            return
        last_ns = 0
        try:
            for schema, channel, message in self._reader.iter_messages(
                topics=None if wanted is None else sorted(wanted), log_time_order=True
            ):
                last_ns = int(message.log_time)
                yield RawMessage(
                    topic=channel.topic,
                    msgtype=_msgtype(schema),
                    log_time_ns=last_ns,
                    data=bytes(message.data),
                    serialization=channel.message_encoding,
                    channel_id=channel.id,
                    publish_time_ns=int(message.publish_time),
                    sequence=int(message.sequence),
                )
        except Exception as err:
            if not is_damaged_input_error(err):
                raise
            raise read_failure(self.path, last_ns, err) from err
