"""The recovery reader (``on_corrupt="skip"``) on damaged records: a garbled length inside
a chunk, a schema that is not text."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from mcap.writer import CompressionType, Writer

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.reader import open_log

_MESSAGE_OPCODE = 0x05


def _plain_mcap(path: Path, chunks: int) -> None:
    """Uncompressed chunks without CRCs: a damaged length inside a chunk is read as is."""
    with path.open("wb") as f:
        writer = Writer(f, chunk_size=64, compression=CompressionType.NONE, enable_crcs=False)
        writer.start(profile="", library="test")
        channel = writer.register_channel(topic="/t", message_encoding="json", schema_id=0)
        for i in range(chunks):
            writer.add_message(channel, log_time=i, data=b'{"i": %d}' % i, publish_time=i)
        writer.finish()


def test_a_length_past_any_read_size_loses_its_chunk(tmp_path: Path) -> None:
    log = tmp_path / "garbled.mcap"
    _plain_mcap(log, chunks=3)
    data = bytearray(log.read_bytes())
    # the message record of the second chunk: opcode, then its uint64 length
    payload = b'{"i": 1}'
    at = data.index(payload) - 2 - 4 - 8 - 8 - 8 - 1  # channel, sequence, times, length
    assert data[at] == _MESSAGE_OPCODE
    data[at + 1 : at + 9] = struct.pack("<Q", 2**64 - 1)  # no stream can read that many
    log.write_bytes(bytes(data))
    with open_log(log, "skip") as recovered:
        read = [m.data for m in recovered.messages()]
        (loss,) = recovered.losses
    # the chunk holding message 1 is lost (the writer put message 2 in it too), not more
    assert read == [b'{"i": 0}']
    assert loss.reason == "mcap_bad_chunk" and "log times 1 to 2 ns" in loss.detail


def test_a_schema_that_is_not_utf8_is_a_read_error(tmp_path: Path) -> None:
    log = tmp_path / "schema.mcap"
    with log.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(
            name="std_msgs/msg/Int32", encoding="ros2msg", data=b"int32 d\xbdata\n"
        )
        channel = writer.register_channel(topic="/t", message_encoding="cdr", schema_id=schema)
        writer.add_message(
            channel, log_time=1, data=b"\x00\x01\x00\x00\x07\x00\x00\x00", publish_time=1
        )
        writer.finish()
    with open_log(log, "skip") as recovered:
        (msg,) = recovered.messages()
        with pytest.raises(LogReadError, match=r"std_msgs/msg/Int32.*does not parse"):
            recovered.decode(msg)
