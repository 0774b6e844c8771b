"""Damaged containers: ``--on-corrupt stop`` gives one ``Error:`` line, ``skip`` uses every
readable message and says how many bytes or chunks were lost and where."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from ratkf_cli.cli import main
from ratkf_cli.logio.reader import open_log

FAST = ["--max-features", "50", "--no-copy-input"]


def _run(log: Path, tmp_path: Path, *flags: str) -> tuple[int, str]:
    out = tmp_path / "o.mcap"
    result = CliRunner().invoke(main, ["run", str(log), "-o", str(out), "--force", *FAST, *flags])
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    if result.exit_code != 0:
        assert not out.exists() and not Path(f"{out}.partial").exists()
    return result.exit_code, result.output


def _one_error(output: str) -> str:
    lines = output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), output
    return lines[0]


def _stops_then_skips(log: Path, tmp_path: Path) -> dict[str, Any]:
    """``run`` stops on ``log`` with one error line suggesting ``--on-corrupt skip``, and
    succeeds with it; its ``--json`` summary."""
    code, output = _run(log, tmp_path)
    assert code == 1
    line = _one_error(output)
    assert str(log) in line and "--on-corrupt skip" in line
    code, output = _run(log, tmp_path, "--on-corrupt", "skip", "--json")
    assert code == 0, output
    summary: dict[str, Any] = json.loads(output)
    return summary


@pytest.fixture(scope="module")
def mcap_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mcap") / "log.mcap"
    result = CliRunner().invoke(main, ["simulate", str(out), "--seconds", "4"])
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.parametrize("fraction", [0.5, 0.9, 0.99])
def test_truncated_mcap(mcap_log: Path, tmp_path: Path, fraction: float) -> None:
    data = mcap_log.read_bytes()
    cut = int(len(data) * fraction)
    log = tmp_path / "cut.mcap"
    log.write_bytes(data[:cut])
    summary = _stops_then_skips(log, tmp_path)
    assert summary["skipped"]["mcap_truncated"] == 1
    assert f"to {cut} unreadable" in summary["first_skip"]["mcap_truncated"]
    # whole chunks (about 1 MB, a dozen images here) are lost with a damaged tail
    assert 0 < summary["images_processed"] < 40


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    """(start, length) of every chunk record's compressed data."""
    offsets = []
    with path.open("rb") as f:
        data = f.read()
    with path.open("rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                start = data.find(record.data[:64])
                offsets.append((start, len(record.data)))
    return offsets


def test_chunk_with_a_bad_crc(mcap_log: Path, tmp_path: Path) -> None:
    data = bytearray(mcap_log.read_bytes())
    chunks = _chunk_offsets(mcap_log)
    assert len(chunks) >= 2
    start, length = chunks[1]  # not the first: it holds the one /tf_static message
    data[start + length // 2] ^= 0x55
    log = tmp_path / "crc.mcap"
    log.write_bytes(bytes(data))
    code, output = _run(log, tmp_path)
    assert code == 1 and str(log) in _one_error(output)
    code, output = _run(log, tmp_path, "--on-corrupt", "skip", "--json")
    assert code == 0, output
    summary = json.loads(output)
    assert summary["skipped"]["mcap_bad_chunk"] == 1
    assert summary["images_processed"] > 0


def test_bad_magic(mcap_log: Path, tmp_path: Path) -> None:
    data = bytearray(mcap_log.read_bytes())
    data[1:4] = b"XYZ"
    log = tmp_path / "magic.mcap"
    log.write_bytes(bytes(data))
    for flags in ([], ["--on-corrupt", "skip"]):
        code, output = _run(log, tmp_path, *flags)
        assert code == 1
        assert str(log) in _one_error(output)


def _bad_crc_copy(mcap_log: Path, tmp_path: Path) -> Path:
    """``mcap_log`` with one byte flipped in its second chunk."""
    data = bytearray(mcap_log.read_bytes())
    start, length = _chunk_offsets(mcap_log)[1]
    data[start + length // 2] ^= 0x55
    log = tmp_path / "crc.mcap"
    log.write_bytes(bytes(data))
    return log


def _invoke(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, list(args))
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    return result.exit_code, result.output


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open_log(path) as log:
        return [(m.topic, m.log_time_ns, m.data) for m in log.messages()]


@pytest.mark.parametrize("damage", ["bad_crc", "truncated"])
def test_convert_copies_what_is_readable(mcap_log: Path, tmp_path: Path, damage: str) -> None:
    if damage == "bad_crc":
        log, reason = _bad_crc_copy(mcap_log, tmp_path), "mcap_bad_chunk"
    else:
        data = mcap_log.read_bytes()
        log, reason = tmp_path / "cut.mcap", "mcap_truncated"
        log.write_bytes(data[: int(len(data) * 0.7)])
    out = tmp_path / "recovered.mcap"
    code, output = _invoke("convert", str(log), str(out))
    assert code == 1
    line = _one_error(output)
    assert str(log) in line and "--on-corrupt skip" in line
    assert not out.exists() and not Path(f"{out}.partial").exists()

    code, output = _invoke("convert", str(log), str(out), "--on-corrupt", "skip", "--json")
    assert code == 0, output
    summary = json.loads(output)
    assert [loss["reason"] for loss in summary["losses"]] == [reason]
    assert str(log) in summary["losses"][0]["detail"]
    # the output is a clean MCAP holding exactly the readable messages, bytes unchanged
    copied = _messages(out)
    original = _messages(mcap_log)
    assert summary["messages"] == len(copied)
    assert 0 < len(copied) < len(original)
    assert set(copied) <= set(original)
    assert summary["metadata"] >= 1  # the simulator's record precedes the damage

    code, output = _invoke("convert", str(log), str(out), "--on-corrupt", "skip", "--force")
    assert code == 0, output
    assert f"lost ({reason}): {log}" in output


def test_info_describes_what_is_readable(mcap_log: Path, tmp_path: Path) -> None:
    data = mcap_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    code, output = _invoke("info", str(cut))
    assert code == 1
    line = _one_error(output)
    assert str(cut) in line and "--on-corrupt skip" in line
    with open_log(mcap_log) as intact:
        total = intact.message_count
    # a bad chunk behind an intact index: info reads the index only, unless told to scan
    for log, reason in (
        (cut, "mcap_truncated"),
        (_bad_crc_copy(mcap_log, tmp_path), "mcap_bad_chunk"),
    ):
        code, output = _invoke("info", str(log), "--on-corrupt", "skip", "--json")
        assert code == 0, output
        described = json.loads(output)
        assert [loss["reason"] for loss in described["losses"]] == [reason]
        assert any("recovery mode" in w for w in described["warnings"])
        assert 0 < described["message_count"] < total
    code, output = _invoke("info", str(mcap_log), "--json")
    assert code == 0 and json.loads(output)["losses"] == []


@pytest.fixture(scope="module")
def ros1_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bag") / "log.bag"
    result = CliRunner().invoke(main, ["simulate", str(out), "--seconds", "2", "--format", "bag"])
    assert result.exit_code == 0, result.output
    return out


def test_ros1_bag_truncated_mid_chunk(ros1_bag: Path, tmp_path: Path) -> None:
    data = ros1_bag.read_bytes()
    log = tmp_path / "cut.bag"
    log.write_bytes(data[: len(data) // 2])
    for flags in ([], ["--on-corrupt", "skip"]):
        code, output = _run(log, tmp_path, *flags)
        assert code == 1
        line = _one_error(output)
        assert str(log) in line and "reindex" in line


@pytest.fixture(scope="module")
def rosbag2_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("r2") / "bag"
    result = CliRunner().invoke(main, ["simulate", str(out), "--seconds", "2", "--format", "db3"])
    assert result.exit_code == 0, result.output
    return out


def test_rosbag2_missing_storage_file(rosbag2_dir: Path, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    shutil.copytree(rosbag2_dir, bag)
    for p in bag.glob("*.db3"):
        p.unlink()
    code, output = _run(bag, tmp_path)
    assert code == 1 and str(bag) in _one_error(output)


def test_rosbag2_broken_metadata(rosbag2_dir: Path, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    shutil.copytree(rosbag2_dir, bag)
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text()[:200] + "\n  : - [ broken")
    code, output = _run(bag, tmp_path)
    assert code == 1 and str(bag) in _one_error(output)


def test_rosbag2_without_metadata_says_what_to_do(rosbag2_dir: Path, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    shutil.copytree(rosbag2_dir, bag)
    (bag / "metadata.yaml").unlink()
    for flags in ([], ["--on-corrupt", "skip"]):  # sqlite3 storage has no recovery mode
        code, output = _run(bag, tmp_path, *flags)
        assert code == 1
        line = _one_error(output)
        assert str(bag) in line and "no metadata.yaml" in line and "ros2 bag reindex" in line


@pytest.fixture(scope="module")
def rosbag2_mcap_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("r2m") / "bag"
    result = CliRunner().invoke(
        main, ["simulate", str(out), "--seconds", "4", "--format", "rosbag2-mcap"]
    )
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.parametrize("metadata", ["kept", "missing", "broken"])
def test_rosbag2_mcap_storage_truncated(
    rosbag2_mcap_dir: Path, tmp_path: Path, metadata: str
) -> None:
    """A recorder killed mid-write: the storage file has no end, and maybe no metadata.yaml."""
    bag = tmp_path / "bag"
    shutil.copytree(rosbag2_mcap_dir, bag)
    (storage,) = bag.glob("*.mcap")
    data = storage.read_bytes()
    storage.write_bytes(data[: int(len(data) * 0.6)])
    meta = bag / "metadata.yaml"
    if metadata == "missing":
        meta.unlink()
    elif metadata == "broken":
        meta.write_text(meta.read_text()[:200] + "\n  : - [ broken")
    summary = _stops_then_skips(bag, tmp_path)
    assert summary["skipped"]["mcap_truncated"] == 1
    assert str(storage) in summary["first_skip"]["mcap_truncated"]
    assert 0 < summary["images_processed"] < 40


def test_rosbag2_mcap_intact_reads_the_same_in_recovery_mode(
    rosbag2_mcap_dir: Path, tmp_path: Path
) -> None:
    runs = []
    for flags in ([], ["--on-corrupt", "skip"]):
        code, output = _run(rosbag2_mcap_dir, tmp_path, "--json", *flags)
        assert code == 0, output
        runs.append(json.loads(output))
    plain, recovered = runs
    assert recovered["images_processed"] == plain["images_processed"] == 40
    assert recovered["methods"] == plain["methods"]
    assert "mcap_truncated" not in recovered["skipped"]


def _split_bag(intact: Path, bag: Path) -> list[Path]:
    """``intact``'s messages in two MCAP storage files (up to 2 s, after), as a recorder
    splitting by duration writes them, and no ``metadata.yaml`` (it was killed)."""
    bag.mkdir()
    parts = [bag / "bag_0.mcap", bag / "bag_1.mcap"]
    for part, window in zip(parts, (["--end", "2"], ["--start", "2.000000001"]), strict=True):
        code, output = _invoke("convert", str(intact), str(part), *window)
        assert code == 0, output
    return parts


def test_rosbag2_mcap_split_storage_is_merged(rosbag2_mcap_dir: Path, tmp_path: Path) -> None:
    (tmp_path / "whole").mkdir()
    code, output = _run(rosbag2_mcap_dir, tmp_path / "whole", "--json")
    assert code == 0, output
    whole = json.loads(output)
    bag = tmp_path / "split"
    _split_bag(rosbag2_mcap_dir, bag)
    code, output = _run(bag, tmp_path)
    assert code == 1
    line = _one_error(output)
    assert "no metadata.yaml" in line and "--on-corrupt skip" in line
    code, output = _run(bag, tmp_path, "--on-corrupt", "skip", "--json")
    assert code == 0, output
    merged = json.loads(output)
    # the same messages in the same order: the same estimates
    assert merged["images_processed"] == whole["images_processed"] == 40
    assert merged["methods"] == whole["methods"]
    assert merged["skipped"] == whole["skipped"]
    assert any("2 storage files (bag_0.mcap, bag_1.mcap)" in w for w in merged["warnings"])
    # one channel per topic, as in the intact bag
    code, output = _invoke("info", str(bag), "--on-corrupt", "skip", "--json")
    assert code == 0, output
    with open_log(rosbag2_mcap_dir) as intact:
        expected = {t.topic: t.count for t in intact.topics()}
    assert {t["topic"]: t["count"] for t in json.loads(output)["topics"]} == expected


def test_rosbag2_mcap_split_storage_with_a_cut_last_file(
    rosbag2_mcap_dir: Path, tmp_path: Path
) -> None:
    bag = tmp_path / "split"
    _, last = _split_bag(rosbag2_mcap_dir, bag)
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 2])
    code, output = _run(bag, tmp_path, "--on-corrupt", "skip", "--json")
    assert code == 0, output
    summary = json.loads(output)
    assert summary["skipped"]["mcap_truncated"] == 1
    assert str(last) in summary["first_skip"]["mcap_truncated"]
    # the first 2 s (20 images) are in the intact file; the cut one loses its first chunk
    assert summary["images_processed"] == 20


def test_rosbag2_mcap_split_storage_with_an_empty_last_file(
    rosbag2_mcap_dir: Path, tmp_path: Path
) -> None:
    """A recorder killed as it opened its next file leaves it empty, or with the magic only."""
    bag = tmp_path / "split"
    first, second = _split_bag(rosbag2_mcap_dir, bag)
    second.write_bytes(b"")
    code, output = _run(bag, tmp_path, "--on-corrupt", "skip", "--json")
    assert code == 0, output
    summary = json.loads(output)
    assert summary["skipped"]["mcap_unreadable_file"] == 1
    assert f"{second}: empty file" in summary["first_skip"]["mcap_unreadable_file"]
    assert summary["images_processed"] == 20
    first.write_bytes(b"")
    (tmp_path / "again").mkdir()
    code, output = _run(bag, tmp_path / "again", "--on-corrupt", "skip")
    assert code == 1
    assert "no storage file is readable" in _one_error(output)


def test_rosbag2_mcap_storage_with_a_bad_chunk(rosbag2_mcap_dir: Path, tmp_path: Path) -> None:
    """The bag opens (its index is intact); the damage is met while streaming.

    rosbags writes uncompressed chunks without CRCs, so a flipped payload byte would go
    unnoticed: the damage is a record length no reader can follow.
    """
    bag = tmp_path / "bag"
    shutil.copytree(rosbag2_mcap_dir, bag)
    (storage,) = bag.glob("*.mcap")
    data = bytearray(storage.read_bytes())
    start, _length = _chunk_offsets(storage)[1]
    assert data[start] == 0x05  # the chunk's first record, a message: opcode, length
    data[start + 1 : start + 9] = struct.pack("<Q", 2**64 - 1)
    storage.write_bytes(bytes(data))
    summary = _stops_then_skips(bag, tmp_path)
    assert summary["skipped"]["mcap_bad_chunk"] == 1
    assert summary["images_processed"] > 0
