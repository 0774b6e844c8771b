"""``ratkf convert``: a lossless copy of any log into one MCAP file.

Every message keeps its bytes, every channel its schema as stored (name, encoding, data)
and its message encoding: ROS 1 input stays ``ros1``/``ros1msg`` (profile ``ros1``), ROS 2
input ``cdr``/``ros2msg`` (profile ``ros2``), protobuf and JSON as they are (no profile
when encodings are mixed). Every MCAP metadata record and attachment of the input (of each
storage file of a rosbag2 directory) is copied as stored, whatever the topic and time
selection, which selects messages only. zstd chunks; written to ``OUT.partial`` and
renamed on success. With ``on_corrupt="skip"`` a damaged MCAP (bare, or a rosbag2 bag's
storage file) is copied as far as it is readable (like ``mcap recover``), and what was
lost is in the summary.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.exceptions import McapError
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from ratkf_cli import __version__
from ratkf_cli.atomic import AtomicFile
from ratkf_cli.errors import ConfigError, LogWriteError
from ratkf_cli.logio.reader import ON_CORRUPT, Loss, open_log
from ratkf_cli.logio.records import ChannelInfo

__all__ = ["ConvertConfig", "ConvertSummary", "TopicCopy", "convert"]

_CHUNK_BYTES = 1 << 20
_NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class ConvertConfig:
    """What :func:`convert` copies where.

    ``topics``, ``start_s`` and ``end_s`` select messages only: every metadata record and
    attachment of the input is copied whatever they say.

    Attributes:
        input_path: any log :func:`ratkf_cli.logio.open_log` reads.
        output_path: the MCAP file to write.
        topics: copy only these topics (empty: every topic).
        start_s: skip messages earlier than this many seconds after the log's first
            message, or ``None``.
        end_s: skip messages later than this many seconds after the log's first message,
            or ``None``.
        force: overwrite an existing output.
        on_corrupt: ``stop`` (a damaged input is an error) or ``skip`` (copy what is
            readable of a damaged MCAP; see :func:`ratkf_cli.logio.open_log`).
    """

    input_path: Path
    output_path: Path
    topics: tuple[str, ...] = ()
    start_s: float | None = None
    end_s: float | None = None
    force: bool = False
    on_corrupt: str = "stop"

    def __post_init__(self) -> None:
        if self.on_corrupt not in ON_CORRUPT:
            raise ConfigError(f"--on-corrupt must be stop or skip, got {self.on_corrupt!r}")
        if self.output_path.resolve() == self.input_path.resolve():
            raise ConfigError(f"{self.output_path}: output would overwrite the input log")
        for name, value in (("--start", self.start_s), ("--end", self.end_s)):
            if value is not None and not value >= 0:
                raise ConfigError(f"{name} must be >= 0 seconds, got {value!r}")
        if self.start_s is not None and self.end_s is not None and self.end_s < self.start_s:
            raise ConfigError(f"--end {self.end_s!r} is before --start {self.start_s!r}")


@dataclass(frozen=True, slots=True)
class TopicCopy:
    """One copied topic: type, messages and payload bytes written."""

    topic: str
    msgtype: str
    message_encoding: str
    messages: int
    bytes: int


@dataclass(slots=True)
class ConvertSummary:
    """What :func:`convert` wrote.

    Attributes:
        input_path: the input log.
        output_path: the MCAP file written.
        profile: the output's MCAP profile (``ros1``, ``ros2`` or ``""``).
        messages: messages copied.
        attachments: MCAP attachments copied (all of the input's).
        metadata: MCAP metadata records copied (all of the input's).
        topics: messages and bytes per copied topic, sorted by topic.
        losses: what could not be read of a damaged input (``on_corrupt="skip"``), in
            file order: its messages are not in the output.
    """

    input_path: str
    output_path: str
    profile: str
    messages: int = 0
    attachments: int = 0
    metadata: int = 0
    topics: list[TopicCopy] = field(default_factory=list)
    losses: tuple[Loss, ...] = ()

    def to_dict(self) -> dict[str, object]:
        """JSON-ready summary (stable keys)."""
        return {
            "input": self.input_path,
            "output": self.output_path,
            "profile": self.profile,
            "messages": self.messages,
            "attachments": self.attachments,
            "metadata": self.metadata,
            "topics": [
                {
                    "topic": t.topic,
                    "msgtype": t.msgtype,
                    "message_encoding": t.message_encoding,
                    "messages": t.messages,
                    "bytes": t.bytes,
                }
                for t in self.topics
            ],
            "losses": [dataclasses.asdict(loss) for loss in self.losses],
        }


def _profile(channels: list[ChannelInfo]) -> str:
    encodings = {c.message_encoding for c in channels}
    if encodings == {"ros1"}:
        return "ros1"
    if encodings == {"cdr"}:
        return "ros2"
    return ""


def convert(config: ConvertConfig) -> ConvertSummary:
    """Copy ``config.input_path`` into the MCAP ``config.output_path``, losslessly.

    The selected messages, and every metadata record and attachment of the input.

    Returns:
        Messages and bytes per topic written, attachments and metadata records copied,
        and what could not be read (``on_corrupt="skip"``).

    Raises:
        LogReadError: the input cannot be read; ConfigError: a ``--topic`` not in the
        log; LogWriteError: the output exists (without ``force``) or cannot be written.
        The output path is never left half-written.
    """
    # Long: one copy pass (messages, attachments, metadata) with its write-error handling
    out = config.output_path
    if out.exists() and not config.force:
        raise LogWriteError(f"{out}: already exists (use --force to overwrite)")
    if out.is_dir():
        raise LogWriteError(f"{out}: is a directory")
    if not out.parent.is_dir():
        raise LogWriteError(f"{out}: directory {str(out.parent)!r} does not exist")
    target = AtomicFile(out)
    with open_log(config.input_path, config.on_corrupt) as log:
        channels = log.channels()
        present = {c.topic for c in channels}
        missing = [t for t in config.topics if t not in present]
        if missing:
            raise ConfigError(
                f"{config.input_path}: --topic {missing[0]!r} is not in the log "
                f"(topics: {', '.join(sorted(present)) or 'none'})"
            )
        if config.topics:
            channels = [c for c in channels if c.topic in config.topics]
        summary = ConvertSummary(str(config.input_path), str(out), _profile(channels))
        summary.losses = log.losses
        start = log.start_ns
        lo = None if config.start_s is None else start + round(config.start_s * _NS)
        hi = None if config.end_s is None else start + round(config.end_s * _NS)
        counts: dict[str, list[int]] = {c.topic: [0, 0] for c in channels}
        try:
            stream: IO[bytes] = target.open()
        except OSError as err:
            raise LogWriteError(
                f"{out}: cannot create {target.partial.name}: {err.strerror}"
            ) from err
        try:
            writer = McapWriter(stream, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD)
            writer.start(profile=summary.profile, library=f"ratkf {__version__} convert")
            for record in log.metadata_records():
                writer.add_metadata(record.name, dict(record.metadata))
                summary.metadata += 1
            for attachment in log.attachments():
                writer.add_attachment(
                    create_time=attachment.create_time_ns,
                    log_time=attachment.log_time_ns,
                    name=attachment.name,
                    media_type=attachment.media_type,
                    data=attachment.data,
                )
                summary.attachments += 1
            ids = _register(writer, channels)
            sequences: dict[int, int] = {}
            wanted = list(config.topics) or None
            for raw in log.messages(wanted):
                if (lo is not None and raw.log_time_ns < lo) or (
                    hi is not None and raw.log_time_ns > hi
                ):
                    continue
                cid = ids[raw.channel_id]
                seq = sequences.get(cid, 0)
                sequences[cid] = seq + 1
                writer.add_message(
                    channel_id=cid,
                    log_time=raw.log_time_ns,
                    data=raw.data,
                    publish_time=raw.publish_time_ns
                    if raw.publish_time_ns is not None
                    else raw.log_time_ns,
                    sequence=raw.sequence if raw.publish_time_ns is not None else seq,
                )
                tally = counts[raw.topic]
                tally[0] += 1
                tally[1] += len(raw.data)
                summary.messages += 1
            writer.finish()  # type: ignore[no-untyped-call]
            target.commit()
        except BaseException as err:
            target.discard()
            if isinstance(err, (OSError, McapError)):
                raise LogWriteError(f"{out}: writing failed: {err}") from err
            raise
    by_topic = {c.topic: c for c in channels}
    summary.topics = [
        TopicCopy(t, by_topic[t].msgtype, by_topic[t].message_encoding, n, size)
        for t, (n, size) in sorted(counts.items())
    ]
    return summary


def _register(writer: McapWriter, channels: list[ChannelInfo]) -> dict[int, int]:
    """Schemas and channels as stored; input channel id → output channel id."""
    schemas: dict[tuple[str, str, bytes], int] = {}
    ids: dict[int, int] = {}
    for ch in channels:
        schema_id = 0
        if ch.schema_encoding or ch.schema_name:
            key = (ch.schema_name, ch.schema_encoding, ch.schema_data)
            schema_id = schemas.get(key, 0)
            if not schema_id:
                schema_id = schemas[key] = writer.register_schema(
                    name=ch.schema_name, encoding=ch.schema_encoding, data=ch.schema_data
                )
        ids[ch.channel_id] = writer.register_channel(
            topic=ch.topic,
            message_encoding=ch.message_encoding,
            schema_id=schema_id,
            metadata=dict(ch.metadata),
        )
    return ids
