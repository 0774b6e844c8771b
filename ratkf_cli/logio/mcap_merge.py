"""The MCAP storage files of a split rosbag2 bag read as one log in recovery mode.

Each file is a :class:`~ratkf_cli.logio.mcap_recover.RecoveringMcapBackend` of its own;
their messages are merged by log time, and equal channels (same topic, encoding, schema
and metadata) of different files become one channel, so a topic keeps one channel id.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.mcap_recover import RecoveringMcapBackend
from ratkf_cli.logio.records import (
    AttachmentInfo,
    AttachmentRecord,
    ChannelInfo,
    Loss,
    MetadataRecord,
    RawMessage,
)

__all__ = ["MergedMcapBackend"]


def _channel_key(ch: ChannelInfo) -> tuple[Any, ...]:
    return (
        ch.topic,
        ch.message_encoding,
        ch.schema_name,
        ch.schema_encoding,
        ch.schema_data,
        tuple(sorted(ch.metadata.items())),
    )


class MergedMcapBackend:
    """Several MCAP files, in the order given, read as one log (see the module docstring).

    Args:
        parts: the readable files' recovery readers; they are closed with this backend.
        bag: the rosbag2 directory the files belong to (its :attr:`path`).
        unreadable: a ``mcap_unreadable_file`` loss for each storage file of the bag
            with nothing readable (empty, or not MCAP), in :attr:`losses` first.
    """

    def __init__(  # noqa: D107
        self, parts: list[RecoveringMcapBackend], bag: Path, unreadable: tuple[Loss, ...] = ()
    ) -> None:
        self.path = bag
        self._parts = parts
        self._unreadable = unreadable
        self._warnings = [
            f"{bag}: rosbag2 directory read from its {len(parts)} storage files "
            f"({', '.join(p.path.name for p in parts)}) in recovery mode "
            "(metadata.yaml not used)",
            *(w for p in parts for w in p.warnings),
        ]
        # one id per distinct channel; each part's own ids map onto it
        self._ids: dict[tuple[int, int], int] = {}
        self._local: dict[int, tuple[int, int]] = {}
        self._channels: dict[int, ChannelInfo] = {}
        by_key: dict[tuple[Any, ...], int] = {}
        for index, part in enumerate(parts):
            for ch in part.channels():
                key = _channel_key(ch)
                cid = by_key.get(key)
                if cid is None:
                    cid = by_key[key] = len(by_key) + 1
                    self._local[cid] = (index, ch.channel_id)
                    self._channels[cid] = dataclasses.replace(ch, channel_id=cid, count=0)
                merged = self._channels[cid]
                self._channels[cid] = dataclasses.replace(merged, count=merged.count + ch.count)
                self._ids[(index, ch.channel_id)] = cid

    def close(self) -> None:
        """Release every file."""
        for part in self._parts:
            part.close()

    @property
    def container(self) -> str:
        """``mcap``."""
        return "mcap"

    @property
    def profile(self) -> str:
        """The first file's MCAP profile."""
        return self._parts[0].profile

    @property
    def warnings(self) -> tuple[str, ...]:
        """What the files' readers found, after a line saying how the bag is read."""
        return tuple(self._warnings)

    @property
    def losses(self) -> tuple[Loss, ...]:
        """What could not be read: the unreadable files, then the others' losses."""
        return (*self._unreadable, *(loss for part in self._parts for loss in part.losses))

    @property
    def start_ns(self) -> int:
        """Log time of the first readable message, ns (0 for none)."""
        return min((p.start_ns for p in self._parts if p.message_count), default=0)

    @property
    def end_ns(self) -> int:
        """Log time of the last readable message, ns (0 for none)."""
        return max((p.end_ns for p in self._parts if p.message_count), default=0)

    @property
    def message_count(self) -> int:
        """Readable messages in all the files."""
        return sum(p.message_count for p in self._parts)

    def channels(self) -> list[ChannelInfo]:
        """The distinct channels of all the files, with their summed message counts."""
        return [self._channels[cid] for cid in sorted(self._channels)]

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """The readable messages of every file, merged by log time."""
        wanted = None if topics is None else sorted(set(topics))
        streams = [self._renumbered(index, wanted) for index in range(len(self._parts))]
        return heapq.merge(*streams, key=lambda m: m.log_time_ns)

    def _renumbered(self, index: int, topics: list[str] | None) -> Iterator[RawMessage]:
        """The messages of file ``index`` with the merged channel ids."""
        for m in self._parts[index].messages(topics):
            yield dataclasses.replace(m, channel_id=self._ids[(index, m.channel_id)])

    def _in_part(self, msg: RawMessage) -> tuple[RecoveringMcapBackend, RawMessage]:
        index, local = self._local[msg.channel_id]
        return self._parts[index], dataclasses.replace(msg, channel_id=local)

    def decode(self, msg: RawMessage) -> Any:
        """Decode a message with the schema of its channel (see ``McapBackend.decode``)."""
        part, local = self._in_part(msg)
        return part.decode(local)

    def to_cdr(self, msg: RawMessage) -> bytes:
        """The message as ROS 2 CDR bytes (see ``McapBackend.to_cdr``)."""
        part, local = self._in_part(msg)
        return part.to_cdr(local)

    def schema_text(self, msgtype: str) -> str:
        """The ROS 2 ``.msg`` text of ``msgtype``, from the first file that stores it.

        Raises:
            LogReadError: no file stores a ROS definition of it.
        """
        for part in self._parts:
            try:
                return part.schema_text(msgtype)
            except LogReadError:
                continue
        raise LogReadError(f"{self.path}: no ROS definition for type {msgtype!r}")

    def metadata_records(self) -> list[MetadataRecord]:
        """The readable metadata records, file by file."""
        return [record for part in self._parts for record in part.metadata_records()]

    def attachments(self) -> Iterator[AttachmentRecord]:
        """The readable attachments, file by file."""
        return itertools.chain.from_iterable(part.attachments() for part in self._parts)

    def attachment_infos(self) -> Iterator[AttachmentInfo]:
        """:meth:`attachments` without the bytes."""
        return itertools.chain.from_iterable(part.attachment_infos() for part in self._parts)
