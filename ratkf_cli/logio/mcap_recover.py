"""Read what is readable of a damaged bare MCAP file (``--on-corrupt skip``).

Like ``mcap recover``: the file is streamed record by record without its summary; a
chunk whose CRC or compression is broken is skipped whole, and reading stops at the
first record that cannot be read (a truncated or garbled tail). Every loss is reported
with its byte range and log times, so no data disappears silently. Metadata records and
attachments (outside the chunks) are read the same way, up to that first unreadable
record.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.backend import Ros1ToCdr, is_damaged_input_error
from ratkf_cli.logio.mcap_backend import McapBackend, _msgtype
from ratkf_cli.logio.mcap_records import attachment_info, attachment_record, metadata_record
from ratkf_cli.logio.records import (
    AttachmentInfo,
    AttachmentRecord,
    Loss,
    MetadataRecord,
    RawMessage,
)
from ratkf_cli.skips import SkipReason

__all__ = ["RecoveringMcapBackend"]


class RecoveringMcapBackend(McapBackend):
    """A damaged bare MCAP read in recovery mode (see the module docstring).

    Args:
        path: the MCAP file; it must at least start with the MCAP magic.
        bag: the rosbag2 directory whose storage file ``path`` is, if any (said in
            :attr:`warnings`: its ``metadata.yaml`` is not used).

    Raises:
        LogReadError: not an MCAP file (bad magic), or nothing readable at all.
    """

    def __init__(self, path: Path, bag: Path | None = None) -> None:  # noqa: D107
        self.path = path
        self._warnings: list[str] = []
        if bag is not None:
            self._warnings.append(
                f"{bag}: rosbag2 directory read from its storage file {path.name} in "
                "recovery mode (metadata.yaml not used)"
            )
        self._losses: list[Loss] = []
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, int] = {}
        self._metadata: list[MetadataRecord] = []
        self._attachment_infos: list[AttachmentInfo] = []
        self._count = self._start = self._end = 0
        self._profile = ""
        self._decoders = {}
        self._stores = {}
        self._ros1 = Ros1ToCdr()
        self._size = path.stat().st_size
        try:
            self._file: IO[bytes] = path.open("rb")
        except OSError as err:
            raise LogReadError(f"{path}: cannot read: {err.strerror}") from err
        self._read_summary()
        for message in self._stream(scan=True):
            cid = message.channel_id
            self._counts[cid] = self._counts.get(cid, 0) + 1
            t = int(message.log_time)
            self._start = t if self._count == 0 else min(self._start, t)
            self._end = max(self._end, t)
            self._count += 1
        if self._losses:
            self._warnings.append(
                f"{path}: damaged MCAP read in recovery mode; "
                + "; ".join(loss.detail for loss in self._losses)
            )

    def _read_summary(self) -> None:
        """Schemas and channels from the summary section, when the end of the file is intact
        (a damaged chunk then loses only its messages, not the channels it declared)."""
        try:
            summary = make_reader(self._file).get_summary()
        except Exception as err:
            if not is_damaged_input_error(err):
                raise
            return
        if summary is not None:
            self._schemas.update(summary.schemas)
            self._channels.update(summary.channels)

    @property
    def losses(self) -> tuple[Loss, ...]:
        """What could not be read, in file order."""
        return tuple(self._losses)

    def _records(self, stream: IO[bytes]) -> Iterator[Any]:
        """The records of ``stream`` (this file), chunks whole, CRCs not checked."""
        return StreamReader(
            stream, emit_chunks=True, validate_crcs=False, record_size_limit=self._size
        ).records

    def _stream(self, scan: bool) -> Iterator[Message]:
        """Messages in file order (each chunk's messages sorted by log time)."""
        self._file.seek(0)
        records = self._records(self._file)
        last_ns = 0
        while True:
            start = self._file.tell()
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as err:
                if not is_damaged_input_error(err):
                    raise
                if start == 0:
                    raise LogReadError(f"{self.path}: not an MCAP file: {err}") from err
                if scan:
                    self._losses.append(
                        Loss(
                            SkipReason.MCAP_TRUNCATED,
                            f"{self.path}: bytes {start} to {self._size} unreadable "
                            f"({self._size - start} bytes after log time {last_ns} ns): "
                            f"{str(err) or type(err).__name__}",
                        )
                    )
                return
            if isinstance(record, Header) and scan:
                self._profile = str(record.profile)
            elif isinstance(record, Schema) and scan:
                self._schemas[record.id] = record
            elif isinstance(record, Channel) and scan:
                self._channels[record.id] = record
            elif isinstance(record, Metadata) and scan:
                self._metadata.append(metadata_record(record))
            elif isinstance(record, Attachment) and scan:
                self._attachment_infos.append(attachment_info(record))
            elif isinstance(record, Message):
                last_ns = int(record.log_time)
                yield record
            elif isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as err:
                    if not is_damaged_input_error(err):
                        raise
                    if scan:
                        self._losses.append(
                            Loss(
                                SkipReason.MCAP_BAD_CHUNK,
                                f"{self.path}: chunk at bytes {start} to {self._file.tell()} "
                                f"skipped (log times {record.message_start_time} to "
                                f"{record.message_end_time} ns): {str(err) or type(err).__name__}",
                            )
                        )
                    continue
                messages = []
                for item in inner:
                    if isinstance(item, Schema) and scan:
                        self._schemas[item.id] = item
                    elif isinstance(item, Channel) and scan:
                        self._channels[item.id] = item
                    elif isinstance(item, Message):
                        messages.append(item)
                messages.sort(key=lambda m: m.log_time)
                for message in messages:
                    last_ns = int(message.log_time)
                    yield message
            elif isinstance(record, (DataEnd, Footer)):
                return

    def metadata_records(self) -> list[MetadataRecord]:
        """The readable metadata records, in file order (those after the first unreadable
        record are lost, as reported in :attr:`losses`)."""
        return list(self._metadata)

    def attachments(self) -> Iterator[AttachmentRecord]:
        """Stream the readable attachments, in file order (those after the first
        unreadable record are lost, as reported in :attr:`losses`).

        Raises:
            LogReadError: the file cannot be opened again.
        """
        try:
            stream: IO[bytes] = self.path.open("rb")
        except OSError as err:
            raise LogReadError(f"{self.path}: cannot read: {err.strerror}") from err
        with stream:
            records = self._records(stream)
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    return
                except Exception as err:
                    if not is_damaged_input_error(err):
                        raise
                    return  # the damaged tail, reported by the scan at open
                if isinstance(record, Attachment):
                    yield attachment_record(record)
                elif isinstance(record, (DataEnd, Footer)):
                    return

    def attachment_infos(self) -> Iterator[AttachmentInfo]:
        """:meth:`attachments` without the bytes, as the scan at open found them (a damaged
        file has no index to trust)."""
        return iter(self._attachment_infos)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Stream the readable messages (``topics``: restrict to these)."""
        wanted = None if topics is None else set(topics)
        for message in self._stream(scan=False):
            channel = self._channels.get(message.channel_id)
            if channel is None or (wanted is not None and channel.topic not in wanted):
                continue
            yield RawMessage(
                topic=channel.topic,
                msgtype=_msgtype(self._schemas.get(channel.schema_id)),
                log_time_ns=int(message.log_time),
                data=bytes(message.data),
                serialization=channel.message_encoding,
                channel_id=channel.id,
                publish_time_ns=int(message.publish_time),
                sequence=int(message.sequence),
            )
