"""MCAP metadata records and attachments through ``open_log``: every backend gives them as
stored (bare MCAP of any profile, rosbag2 MCAP storage, the recovery reader), and the
containers without them (ROS 1, sqlite3) give none."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import SeekingReader
from mcap.writer import IndexType, Writer

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio import AttachmentInfo, AttachmentRecord, MetadataRecord, mcap_records, open_log
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate

EXTERNAL = Path(__file__).resolve().parents[2].parent / "shared" / "external_logs"

METADATA = [
    ("calibration", {"camera": "left", "fx": "480.0"}),
    ("empty", {}),
    ("unicode ü", {"ключ": "значение\nzweite Zeile"}),
]
ATTACHMENTS = [
    ("calib.yaml", "text/yaml", 1_700_000_000_000_000_001, 1_600_000_000_000_000_002, b"fx: 1\n"),
    ("blob.bin", "", 2**63 + 7, 0, bytes(range(256)) * 3),
    ("nothing", "application/octet-stream", 0, 0, b""),
]

MetadataSpec = tuple[str, dict[str, str]]
AttachmentSpec = tuple[str, str, int, int, bytes]
Records = tuple[list[MetadataSpec], list[AttachmentSpec]]


def _as_records(
    metadata: list[MetadataSpec], attachments: list[AttachmentSpec]
) -> tuple[list[MetadataRecord], list[AttachmentRecord]]:
    """What ratkf's reader must give for records the mcap reader reads."""
    return (
        [MetadataRecord(n, m) for n, m in metadata],
        [AttachmentRecord(n, t, lt, ct, d) for n, t, lt, ct, d in attachments],
    )


def _read(
    path: Path, on_corrupt: str = "stop"
) -> tuple[list[MetadataRecord], list[AttachmentRecord]]:
    with open_log(path, on_corrupt) as log:
        return list(log.metadata_records()), list(log.attachments())


def _json_mcap(path: Path) -> Path:
    """A small JSON-encoded MCAP (no profile: read by ratkf's own mcap backend)."""
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="ratkf-tests")
        schema = writer.register_schema("test.Point", "jsonschema", b'{"type": "object"}')
        channel = writer.register_channel("/points", "json", schema)
        for i in range(5):
            writer.add_message(channel, 1_000 + i, json.dumps({"x": i}).encode(), 1_000 + i)
        writer.finish()
    return path


@pytest.mark.parametrize("index_types", [IndexType.ALL, IndexType.NONE], ids=["indexed", "bare"])
def test_bare_mcap_gives_every_record_as_stored(
    tmp_path: Path,
    mcap_with_extras: Callable[..., Path],
    read_mcap_records: Callable[[Path], Records],
    index_types: IndexType,
) -> None:
    src = mcap_with_extras(
        _json_mcap(tmp_path / "plain.mcap"), tmp_path / "x.mcap", METADATA, ATTACHMENTS, index_types
    )
    if index_types == IndexType.NONE:  # the mcap reader trusts the (empty) indexes
        assert read_mcap_records(src) == ([], [])
    else:
        assert read_mcap_records(src) == (METADATA, ATTACHMENTS)
    with open_log(src) as log:
        assert log.encodings == ("json",)
        assert log.metadata_records() == _as_records(METADATA, ATTACHMENTS)[0]
        # attachments stream on a handle of their own, beside the messages
        messages = log.messages()
        pairs = list(zip(log.attachments(), messages, strict=False))
        assert [a for a, _m in pairs] == _as_records(METADATA, ATTACHMENTS)[1]
        assert [m.log_time_ns for _a, m in pairs] + [m.log_time_ns for m in messages] == [
            1_000,
            1_001,
            1_002,
            1_003,
            1_004,
        ]


def _rosbag2_with_extras(
    tmp_path: Path, mcap_with_extras: Callable[..., Path]
) -> tuple[Path, Path]:
    """A simulated rosbag2 directory whose MCAP storage file holds METADATA and ATTACHMENTS
    besides its own records: ``(directory, storage file)``."""
    bag = tmp_path / "bag"
    simulate(
        SimulateConfig(
            out=bag, scenario=CorridorScenario(seconds=0.5, fps=5.0), format="rosbag2-mcap"
        )
    )
    (storage,) = sorted(bag.glob("*.mcap"))
    plain = tmp_path / "storage.mcap"
    storage.replace(plain)
    mcap_with_extras(plain, storage, METADATA, ATTACHMENTS)
    return bag, storage


def test_ros2_mcap_file_and_rosbag2_mcap_storage(
    tmp_path: Path,
    sample_log: Path,
    mcap_with_extras: Callable[..., Path],
    read_mcap_records: Callable[[Path], Records],
) -> None:
    src = mcap_with_extras(sample_log, tmp_path / "corridor.mcap", METADATA, ATTACHMENTS)
    metadata, attachments = read_mcap_records(src)
    assert [n for n, _m in metadata] == ["ratkf.simulate", "calibration", "empty", "unicode ü"]
    assert _read(src) == _as_records(metadata, attachments)

    bag, storage = _rosbag2_with_extras(tmp_path, mcap_with_extras)
    metadata, attachments = read_mcap_records(storage)
    assert attachments == ATTACHMENTS and metadata[-3:] == METADATA
    with open_log(bag) as log:
        assert log.container == "rosbag2"
        assert log.message_count > 0
    assert _read(bag) == _as_records(metadata, attachments)


def test_ros1_bag_and_sqlite3_have_none(tmp_path: Path) -> None:
    scenario = CorridorScenario(seconds=0.5, fps=5.0)
    for out, fmt in ((tmp_path / "log.bag", "bag"), (tmp_path / "db3", "db3")):
        simulate(SimulateConfig(out=out, scenario=scenario, format=fmt))
        with open_log(out) as log:
            assert log.container in ("rosbag1", "rosbag2")
        assert _read(out) == ([], [])


def test_recovery_keeps_the_records_before_the_damage(
    tmp_path: Path,
    sample_log: Path,
    mcap_with_extras: Callable[..., Path],
    read_mcap_records: Callable[[Path], Records],
) -> None:
    src = mcap_with_extras(sample_log, tmp_path / "corridor.mcap", METADATA, ATTACHMENTS)
    metadata, attachments = read_mcap_records(src)
    assert _read(src, "skip") == _as_records(metadata, attachments)  # intact: all of them
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogReadError) as err:
        _read(cut)
    assert str(err.value).startswith(f"{cut}: ") and "\n" not in str(err.value)
    # the first extra record of each kind is written before the messages, the rest after
    assert _read(cut, "skip") == _as_records(metadata[:2], attachments[:1])
    with open_log(cut, "skip") as log:
        assert [loss.reason for loss in log.losses] == ["mcap_truncated"]


@pytest.mark.skipif(not EXTERNAL.is_dir(), reason=f"{EXTERNAL} is absent")
def test_reductstore_demo_metadata(read_mcap_records: Callable[[Path], Records]) -> None:
    src = EXTERNAL / "reductstore_demo.mcap"
    metadata, attachments = read_mcap_records(src)
    assert [n for n, _m in metadata] == ["rosbag2", "rosbag2"] and attachments == []
    assert _read(src) == _as_records(metadata, attachments)


def _infos(records: list[AttachmentRecord]) -> list[AttachmentInfo]:
    return [
        AttachmentInfo(a.name, a.media_type, len(a.data), a.log_time_ns, a.create_time_ns)
        for a in records
    ]


@pytest.mark.parametrize("index_types", [IndexType.ALL, IndexType.NONE], ids=["indexed", "bare"])
def test_attachment_infos_without_the_bytes(
    tmp_path: Path,
    mcap_with_extras: Callable[..., Path],
    index_types: IndexType,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Names, media types, sizes and times: from the index when complete, where no
    attachment is read, else from the attachments streamed."""
    src = mcap_with_extras(
        _json_mcap(tmp_path / "plain.mcap"), tmp_path / "x.mcap", METADATA, ATTACHMENTS, index_types
    )
    expected = _infos(_as_records(METADATA, ATTACHMENTS)[1])
    assert [i.size for i in expected] == [6, 768, 0]
    with open_log(src) as log:
        if index_types == IndexType.ALL:

            def no_read(*_args: object, **_kwargs: object) -> None:
                raise AssertionError("an attachment was read")

            monkeypatch.setattr(SeekingReader, "iter_attachments", no_read)
            monkeypatch.setattr(mcap_records, "_streamed", no_read)
        assert list(log.attachment_infos()) == expected


def test_attachment_infos_of_rosbag2_storage_and_a_damaged_file(
    tmp_path: Path, sample_log: Path, mcap_with_extras: Callable[..., Path]
) -> None:
    bag, _storage = _rosbag2_with_extras(tmp_path, mcap_with_extras)
    with open_log(bag) as log:
        assert list(log.attachment_infos()) == _infos(list(log.attachments()))
        assert len(list(log.attachment_infos())) == len(ATTACHMENTS)
    src = mcap_with_extras(sample_log, tmp_path / "corridor.mcap", METADATA, ATTACHMENTS)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    with open_log(cut, "skip") as log:  # the recovery reader: those before the damage
        assert list(log.attachment_infos()) == _infos(list(log.attachments()))
        assert len(list(log.attachment_infos())) == 1
