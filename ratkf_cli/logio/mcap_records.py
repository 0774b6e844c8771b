"""The MCAP metadata records and attachments of a log, read with the ``mcap`` reader.

Both live outside the messages: :func:`read_metadata` lists the metadata records (small,
name and string map) and :func:`iter_attachments` streams the attachments (possibly
large files) of one MCAP file, in file order. The summary's indexes are used when they
account for every record its statistics count; otherwise (no summary, or a writer that
left the indexes out) the file's records are streamed with chunks left compressed, so a
record is never lost for want of an index.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import IO, TypeVar

from mcap.reader import SeekingReader, make_reader
from mcap.records import Attachment, DataEnd, Footer, Metadata
from mcap.stream_reader import StreamReader

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.backend import is_damaged_input_error
from ratkf_cli.logio.records import AttachmentRecord, MetadataRecord

__all__ = ["attachment_record", "iter_attachments", "metadata_record", "read_metadata"]

_R = TypeVar("_R", Metadata, Attachment)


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
    done = 0
    try:
        with path.open("rb") as f:
            for record in _records(f, Attachment):
                yield attachment_record(record)
                done += 1
    except Exception as err:
        if not is_damaged_input_error(err):
            raise
        raise LogReadError(
            f"{path}: cannot read MCAP attachments after {done} of them: {err}"
        ) from err


def _records(f: IO[bytes], kind: type[_R]) -> Iterator[_R]:
    """The records of type ``kind``: through the summary's indexes when they hold every
    record the statistics count, else by streaming the file (chunks not decompressed)."""
    reader = make_reader(f)
    summary = reader.get_summary() if isinstance(reader, SeekingReader) else None
    if summary is not None:
        if kind is Metadata:
            indexed, source = len(summary.metadata_indexes), reader.iter_metadata()
        else:
            indexed, source = len(summary.attachment_indexes), reader.iter_attachments()
        stats = summary.statistics
        if stats is None:
            complete = indexed > 0
        else:
            counted = stats.metadata_count if kind is Metadata else stats.attachment_count
            complete = int(counted) <= indexed
        if complete:
            for record in source:
                if isinstance(record, kind):
                    yield record
            return
    f.seek(0)
    for item in StreamReader(f, skip_magic=False, emit_chunks=True).records:
        if isinstance(item, kind):
            yield item
        elif isinstance(item, (DataEnd, Footer)):
            return
