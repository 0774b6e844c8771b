"""The input copier of ``ratkf run``: input messages, metadata and attachments as stored.

``--copy-input`` (the default) copies every ROS input message into the output (ROS 1
converted to CDR), and the input's MCAP metadata records and attachments. What cannot
be copied is counted as skipped in the run summary: ``/ratkf/...`` topics and a
``"ratkf"`` metadata record of an earlier ratkf output, protobuf and JSON channels
(``not_copied_<encoding>``, :func:`ratkf_cli.skips.not_copied`). See ``formats/README.md``.
"""

from __future__ import annotations

from ratkf_cli.logio.reader import Log
from ratkf_cli.logio.records import RawMessage
from ratkf_cli.output.writer import METADATA_NAME, OutputWriter, is_output_topic
from ratkf_cli.skips import SkipReason, not_copied
from ratkf_cli.summary import RunSummary

__all__ = ["InputCopier"]


class InputCopier:
    """Copies a run's input into its output and counts what it copies in ``summary``."""

    def __init__(self, log: Log, writer: OutputWriter, summary: RunSummary) -> None:
        self.log = log
        self.writer = writer
        self.summary = summary
        self.schemas: dict[str, str] = {}  # schema text by message type

    def copy_records(self) -> None:
        """Copy the input's MCAP metadata records and attachments as stored."""
        for record in self.log.metadata_records():
            if record.name == METADATA_NAME:
                # an earlier ratkf output as input: a second record would clash with this
                # run's own (readers take the "ratkf" record as this run's configuration)
                self.summary.skip(
                    SkipReason.NOT_COPIED_RATKF_METADATA,
                    f"metadata record {record.name!r}: input holds ratkf output",
                )
                continue
            self.writer.copy_metadata(record.name, record.metadata)
            self.summary.metadata_copied += 1
        for attachment in self.log.attachments():
            self.writer.copy_attachment(
                attachment.name,
                attachment.media_type,
                attachment.data,
                attachment.log_time_ns,
                attachment.create_time_ns,
            )
            self.summary.attachments_copied += 1

    def copy(self, raw: RawMessage) -> None:
        """Copy one input message (ROS 1 as CDR), or count why it is not copied."""
        if is_output_topic(raw.topic):
            # an earlier ratkf output as input: its results would mix with this run's
            self.summary.skip(
                SkipReason.NOT_COPIED_RATKF_TOPIC, f"{raw.topic}: input holds ratkf output"
            )
            return
        if raw.serialization not in ("cdr", "ros1"):
            # protobuf/JSON channels have no CDR form; the output stays a pure ROS 2 MCAP
            self.summary.skip(
                not_copied(raw.serialization),
                f"{raw.topic}: {raw.msgtype or 'schemaless'} messages are "
                f"{raw.serialization or 'of no encoding'}, not ROS (use ratkf convert to "
                "keep them)",
            )
            return
        schema = self.schemas.get(raw.msgtype)
        if schema is None:
            schema = self.schemas[raw.msgtype] = self.log.schema_text(raw.msgtype)
        self.writer.copy_message(
            raw.topic, raw.msgtype, schema, self.log.to_cdr(raw), raw.log_time_ns
        )
        self.summary.messages_copied += 1
