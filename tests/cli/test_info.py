"""``ratkf info``: the MCAP metadata records and attachments, in text and ``--json``."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.writer import IndexType

from ratkf_cli.cli import main
from ratkf_cli.logio.info import MetadataSummary, describe_log
from ratkf_cli.logio.records import AttachmentInfo
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate

#: added to a copy of the sample: the first of each before the messages, the rest after
METADATA = [("calibration", {"b": "2", "a": "1"}), ("empty", {})]
ATTACHMENTS = [
    (
        "calibration.yaml",
        "text/yaml",
        1_700_000_000_500_000_000,
        1_600_000_000_000_000_000,
        b"k" * 1234,
    ),
    ("blob.bin", "", 7, 0, b""),
]
#: the sample's own record (written by ``ratkf simulate``) comes first
SAMPLE_RECORD = (
    "ratkf.simulate",
    ["parameters", "ratkf_version", "scenario", "seed", "truth_file"],
)

#: the keys ``--json`` gave before metadata and attachments, in order (other programs parse them)
OLD_KEYS = [
    "path",
    "container",
    "profile",
    "encodings",
    "message_count",
    "start_ns",
    "end_ns",
    "duration_s",
    "topics",
    "camera_infos",
    "tf_tree",
    "run_selection",
    "run_problem",
    "warnings",
]


def _info(*args: str) -> str:
    result = CliRunner().invoke(main, ["info", *args])
    assert result.exit_code == 0, result.output
    assert "Traceback" not in result.output
    return result.output


@pytest.fixture(params=[IndexType.ALL, IndexType.NONE], ids=["indexed", "unindexed"])
def extras_log(
    request: pytest.FixtureRequest,
    sample_log: Path,
    tmp_path: Path,
    mcap_with_extras: Callable[..., Path],
) -> Path:
    """The sample with two more metadata records and two attachments, with the summary's
    indexes (read through them) or without (read by streaming the file)."""
    return mcap_with_extras(
        sample_log, tmp_path / "extras.mcap", METADATA, ATTACHMENTS, index_types=request.param
    )


def test_text_lists_metadata_and_attachments(extras_log: Path) -> None:
    out = _info(str(extras_log))
    expected = (
        "\nmetadata records:\n"
        "  ratkf.simulate (5 keys)\n"
        "  calibration (2 keys)\n"
        "  empty (0 keys)\n"
        "attachments:\n"
        "  calibration.yaml (text/yaml, 1234 bytes, log time 1700000000.500 s)\n"
        "  blob.bin (no media type, 0 bytes, log time 0.000 s)\n"
        "\nrun would use: "
    )
    assert expected in out
    # after the topic table and the tf tree, before the pairing
    assert out.index("/tf_static") < out.index("metadata records:") < out.index("run would use")


def test_json_lists_metadata_and_attachments(extras_log: Path, sample_log: Path) -> None:
    doc = json.loads(_info(str(extras_log), "--json"))
    assert doc["metadata"] == [
        {"name": SAMPLE_RECORD[0], "keys": SAMPLE_RECORD[1]},
        {"name": "calibration", "keys": ["a", "b"]},
        {"name": "empty", "keys": []},
    ]
    assert doc["attachments"] == [
        {
            "name": "calibration.yaml",
            "media_type": "text/yaml",
            "size": 1234,
            "log_time_ns": 1_700_000_000_500_000_000,
            "create_time_ns": 1_600_000_000_000_000_000,
        },
        {"name": "blob.bin", "media_type": "", "size": 0, "log_time_ns": 7, "create_time_ns": 0},
    ]
    # every earlier key is kept, in its place, with the values the sample itself gives
    assert list(doc) == [*OLD_KEYS, "metadata", "attachments", "losses"]
    plain = json.loads(_info(str(sample_log), "--json"))
    assert {k: doc[k] for k in OLD_KEYS[1:]} == {k: plain[k] for k in OLD_KEYS[1:]}


def test_library_gives_typed_summaries_without_bytes(extras_log: Path) -> None:
    info = describe_log(extras_log)
    assert info.metadata[1:] == (
        MetadataSummary("calibration", ("a", "b")),
        MetadataSummary("empty", ()),
    )
    assert info.attachments == (
        AttachmentInfo(
            "calibration.yaml",
            "text/yaml",
            1234,
            1_700_000_000_500_000_000,
            1_600_000_000_000_000_000,
        ),
        AttachmentInfo("blob.bin", "", 0, 7, 0),
    )
    assert [f.name for f in dataclasses.fields(AttachmentInfo)] == [
        "name",
        "media_type",
        "size",
        "log_time_ns",
        "create_time_ns",
    ]


def test_sample_shows_its_simulate_record(sample_log: Path) -> None:
    out = _info(str(sample_log))
    assert "\nmetadata records:\n  ratkf.simulate (5 keys)\n\nrun would use" in out
    assert "attachments:" not in out


def test_reductstore_demo_shows_its_two_rosbag2_records(external_logs: Path) -> None:
    log = str(external_logs / "reductstore_demo.mcap")
    out = _info(log)
    assert "\nmetadata records:\n  rosbag2 (1 key)\n  rosbag2 (1 key)\n\nrun cannot use" in out
    assert "attachments:" not in out
    doc = json.loads(_info(log, "--json"))
    assert doc["metadata"] == [{"name": "rosbag2", "keys": ["serialized_metadata"]}] * 2
    assert doc["attachments"] == []


def test_ros1_bag_shows_none(tmp_path: Path) -> None:
    bag = tmp_path / "corridor.bag"
    simulate(
        SimulateConfig(out=bag, scenario=CorridorScenario(seconds=0.5, fps=10.0), format="bag")
    )
    out = _info(str(bag))
    assert "metadata records:" not in out and "attachments:" not in out
    assert "\n\nrun would use" in out  # no empty section left behind
    doc = json.loads(_info(str(bag), "--json"))
    assert doc["container"] == "rosbag1"
    assert doc["metadata"] == [] and doc["attachments"] == []


def test_damaged_attachment_is_a_warning(
    sample_log: Path, tmp_path: Path, mcap_with_extras: Callable[..., Path]
) -> None:
    """An unindexed MCAP whose last attachment (after the messages) has a broken name
    length: the messages and the first attachment are listed, the damage is a warning."""
    log = mcap_with_extras(
        sample_log, tmp_path / "extras.mcap", METADATA, ATTACHMENTS, index_types=IndexType.NONE
    )
    data = bytearray(log.read_bytes())
    at = data.rfind(b"blob.bin")
    data[at - 4 : at] = (0x7FFFFFFF).to_bytes(4, "little")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    out = _info(str(bad))
    assert "/camera/image_raw/compressed" in out and "run would use" in out
    assert "attachments:\n  calibration.yaml (text/yaml, 1234 bytes," in out
    assert f"warning: {bad}: cannot read MCAP attachments after 1 of them: " in out
    assert f"warning: {bad}: cannot read MCAP metadata records: " in out
    doc = json.loads(_info(str(bad), "--json"))
    assert [a["name"] for a in doc["attachments"]] == ["calibration.yaml"]
    assert doc["metadata"] == []


def test_truncated_file_is_one_error_line(
    sample_log: Path, tmp_path: Path, mcap_with_extras: Callable[..., Path]
) -> None:
    log = mcap_with_extras(sample_log, tmp_path / "extras.mcap", METADATA, ATTACHMENTS)
    bad = tmp_path / "truncated.mcap"
    bad.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    result = CliRunner().invoke(main, ["info", str(bad)])
    lines = result.output.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1, result.output
    assert lines[0].startswith(f"Error: {bad}: ")
