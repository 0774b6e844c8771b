"""The MCAP metadata records and attachments of a log, read with the ``mcap`` reader.

Both live outside the messages: :func:`read_metadata` lists the metadata records (small,
name and string map) and :func:`iter_attachments` streams the attachments (possibly
large files) of one MCAP file, in file order. The summary's indexes are used when they
account for every record its statistics count; otherwise (no summary, or a writer that
left the indexes out) the file's records are streamed with chunks left compressed, so a
record is never lost for want of an index.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, TypeVar

from mcap.reader import SeekingReader, make_reader
from mcap.records import Attachment, DataEnd, Footer, Metadata
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.backend import is_damaged_input_error
from ratkf_cli.logio.records import AttachmentInfo, AttachmentRecord, MetadataRecord

__all__ = [
    "attachment_info",
    "attachment_record",
    "iter_attachment_infos",
    "iter_attachments",
    "metadata_record",
    "read_metadata",
]

_R = TypeVar("_R", Metadata, Attachment)
_T = TypeVar("_T")


def metadata_record(record: Metadata) -> MetadataRecord:
    """The :class:`MetadataRecord` of an ``mcap`` metadata record."""
    return MetadataRecord(name=str(record.name), metadata=dict(record.metadata))


def attachment_record(record: Attachment) -> AttachmentRecord:
    """The :class:`AttachmentRecord` of an ``mcap`` attachment record."""
    return AttachmentRecord(
        name=str(record.name),
        media_type=str(record.media_type),
        log_time_ns=int(record.log_time),
        create_time_ns=int(record.create_time),
        data=bytes(record.data),
    )


def read_metadata(path: Path) -> list[MetadataRecord]:
    """Every metadata record of the MCAP file ``path``, in file order.

    Raises:
        LogReadError: the file cannot be opened or a record cannot be read.
    """
    try:
        with path.open("rb") as f:
            return [metadata_record(m) for m in _records(f, Metadata)]
    except Exception as err:
        if not is_damaged_input_error(err):
            raise
        raise LogReadError(f"{path}: cannot read MCAP metadata records: {err}") from err


def iter_attachments(path: Path) -> Iterator[AttachmentRecord]:
    """Stream every attachment of the MCAP file ``path``, in file order.

    The file is opened on its own handle, so messages may be read meanwhile.

    Raises:
        LogReadError: the file cannot be opened or an attachment cannot be read (the
            attachments before it have been given).
    """
    return _guarded(path, lambda f: map(attachment_record, _records(f, Attachment)))


def iter_attachment_infos(path: Path) -> Iterator[AttachmentInfo]:
    """Name, media type, size and times of every attachment of the MCAP file ``path``.

    Taken from the summary's attachment indexes when they hold every attachment (no
    attachment is read), else from the attachments streamed one at a time.

    Raises:
        LogReadError: as :func:`iter_attachments`.
    """

    def infos(f: IO[bytes]) -> Iterator[AttachmentInfo]:
        found = _indexed(f, Attachment)
        if found is None:
            return (attachment_info(a) for a in _streamed(f, Attachment))
        return (
            AttachmentInfo(
                name=str(i.name),
                media_type=str(i.media_type),
                size=int(i.data_size),
                log_time_ns=int(i.log_time),
                create_time_ns=int(i.create_time),
            )
            for i in found[1].attachment_indexes
        )

    return _guarded(path, infos)


def attachment_info(record: Attachment) -> AttachmentInfo:
    """The :class:`AttachmentInfo` of an ``mcap`` attachment record read whole."""
    return AttachmentInfo(
        name=str(record.name),
        media_type=str(record.media_type),
        size=len(record.data),
        log_time_ns=int(record.log_time),
        create_time_ns=int(record.create_time),
    )


def _guarded(path: Path, items: Callable[[IO[bytes]], Iterable[_T]]) -> Iterator[_T]:
    """``items`` of the open file ``path``; a damaged file ends in one :class:`LogReadError`
    naming how many attachments came before the damage."""
    done = 0
    try:
        with path.open("rb") as f:
            for item in items(f):
                yield item
                done += 1
    except Exception as err:
        if not is_damaged_input_error(err):
            raise
        raise LogReadError(
            f"{path}: cannot read MCAP attachments after {done} of them: {err}"
        ) from err


def _indexed(f: IO[bytes], kind: type[_R]) -> tuple[SeekingReader, Summary] | None:
    """The reader and summary of ``f`` when its indexes hold every record of ``kind``
    that its statistics count (with no statistics: when there is an index at all)."""
    reader = make_reader(f)
    if not isinstance(reader, SeekingReader):
        return None
    summary = reader.get_summary()
    if summary is None:
        return None
    indexes = summary.metadata_indexes if kind is Metadata else summary.attachment_indexes
    indexed = len(indexes)
    stats = summary.statistics
    if stats is None:
        complete = indexed > 0
    else:
        counted = stats.metadata_count if kind is Metadata else stats.attachment_count
        complete = int(counted) <= indexed
    return (reader, summary) if complete else None


def _records(f: IO[bytes], kind: type[_R]) -> Iterator[_R]:
    """The records of type ``kind``: through the summary's indexes when they hold every
    record the statistics count, else by streaming the file (chunks not decompressed)."""
    found = _indexed(f, kind)
    if found is None:
        yield from _streamed(f, kind)
        return
    reader = found[0]
    source = reader.iter_metadata() if kind is Metadata else reader.iter_attachments()
    for record in source:
        if isinstance(record, kind):
            yield record


def _streamed(f: IO[bytes], kind: type[_R]) -> Iterator[_R]:
    """The records of type ``kind`` of ``f`` read from its start (chunks not decompressed)."""
    f.seek(0)
    for item in StreamReader(f, skip_magic=False, emit_chunks=True).records:
        if isinstance(item, kind):
            yield item
        elif isinstance(item, (DataEnd, Footer)):
            return
