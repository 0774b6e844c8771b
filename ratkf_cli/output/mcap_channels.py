"""The schema and channel records of one output MCAP, and each channel's sequence numbers.

One schema record per ``(msgtype, schema text)`` and one channel per ``(topic, schema)``,
each registered once, on the writer thread
(:class:`~ratkf_cli.output.writer_thread.WriterThread`, the only thread that touches the
mcap ``Writer``); messages are numbered per channel from 0. The output's own messages use
the output type store's schema texts; a copied input message brings its own (so a copied
``/tf`` whose definition text differs from the writer's own gets its own channel on the
same topic, each decodable with its schema).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mcap.writer import Writer

from ratkf_cli.output.typestore import schema_text
from ratkf_cli.output.writer_thread import WriterThread

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["McapChannels"]


class McapChannels:
    """The records registered so far in one MCAP (see the module docstring)."""

    def __init__(self, typestore: Typestore) -> None:
        """Nothing registered yet; ``typestore`` gives the output's own schema texts."""
        self._typestore = typestore
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[tuple[str, int], int] = {}
        self._sequence: dict[int, int] = {}
        self._own_schemas: dict[str, str] = {}

    def own_schema(self, msgtype: str) -> str:
        """The ``ros2msg`` text of an output message type (built once)."""
        text = self._own_schemas.get(msgtype)
        if text is None:
            text = self._own_schemas[msgtype] = schema_text(self._typestore, msgtype)
        return text

    def add(
        self,
        writer: Writer,
        thread: WriterThread,
        topic: str,
        msgtype: str,
        text: str,
        message: tuple[bytes, int, int],
        what: str,
    ) -> None:
        """Queue one message on ``thread``: ``message`` is ``(cdr, log_time_ns,
        publish_time_ns)``, on the channel of ``topic`` with schema ``(msgtype, text)``
        (registered first if new); ``what`` names it in a write error."""
        data, log_time_ns, publish_time_ns = message
        channel_id = self._channel(writer, thread, topic, msgtype, text)
        sequence = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = sequence + 1
        thread.submit(
            writer.add_message,
            nbytes=len(data),
            label=what,
            channel_id=channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=publish_time_ns,
            sequence=sequence,
        )

    def _channel(
        self, writer: Writer, thread: WriterThread, topic: str, msgtype: str, text: str
    ) -> int:
        schema_id = self._schemas.get((msgtype, text))
        if schema_id is None:
            schema_id = thread.call(
                writer.register_schema, name=msgtype, encoding="ros2msg", data=text.encode()
            )
            self._schemas[(msgtype, text)] = schema_id
        channel_id = self._channels.get((topic, schema_id))
        if channel_id is None:
            channel_id = thread.call(
                writer.register_channel, topic=topic, message_encoding="cdr", schema_id=schema_id
            )
            self._channels[(topic, schema_id)] = channel_id
        return channel_id
