"""``ratkf convert``: lossless copies that rosbags and mcap-ros2-support both read (issue 3,
Done-when 5), ROS 1 kept as ros1, protobuf kept as protobuf, atomic write, every MCAP
metadata record and attachment kept."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from ratkf_cli.cli import main
from ratkf_cli.logio import open_log
from ratkf_cli.logio.convert import ConvertConfig, convert
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate

EXTERNAL = Path(__file__).resolve().parents[2].parent / "shared" / "external_logs"


def _per_topic(path: Path) -> tuple[Counter[str], Counter[str]]:
    """Messages and payload bytes per topic, read through ratkf's own reader."""
    counts: Counter[str] = Counter()
    sizes: Counter[str] = Counter()
    with open_log(path) as log:
        for raw in log.messages():
            counts[raw.topic] += 1
            sizes[raw.topic] += len(raw.data)
    return counts, sizes


@pytest.fixture(scope="module")
def ros2_inputs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("convert_in")
    scenario = CorridorScenario(seconds=1.0, fps=5.0)
    logs = [root / "c_db3", root / "c_rosbag2"]
    for log, fmt in zip(logs, ("db3", "rosbag2-mcap"), strict=True):
        simulate(SimulateConfig(out=log, scenario=scenario, format=fmt, raw_images=True))
    for name in ("rosbags-rs_test_bag_mcap", "rosbags-rs_test_bag_sqlite3"):
        if (EXTERNAL / name).is_dir():
            logs.append(EXTERNAL / name)
    return logs


def _convert(src: Path, dst: Path, *args: str) -> None:
    result = CliRunner().invoke(main, ["convert", str(src), str(dst), *args])
    assert result.exit_code == 0, result.output


def test_ros2_copies_open_with_rosbags_and_mcap_ros2_with_same_counts_and_bytes(
    ros2_inputs: list[Path], tmp_path: Path
) -> None:
    for src in ros2_inputs:
        out = tmp_path / f"{src.name}.mcap"
        _convert(src, out)
        counts, sizes = _per_topic(src)
        with AnyReader([out]) as reader:
            got_counts = Counter(c.topic for c, _t, _d in reader.messages())
            got_sizes: Counter[str] = Counter()
            for conn, _t, data in reader.messages():
                reader.deserialize(data, conn.msgtype)
                got_sizes[conn.topic] += len(data)
        assert (got_counts, got_sizes) == (counts, sizes), src.name
        mcap_counts: Counter[str] = Counter()
        mcap_sizes: Counter[str] = Counter()
        with out.open("rb") as f:
            reader2 = make_reader(f, decoder_factories=[DecoderFactory()])
            assert reader2.get_header().profile == "ros2"
            for _s, channel, message, _decoded in reader2.iter_decoded_messages():
                mcap_counts[channel.topic] += 1
                mcap_sizes[channel.topic] += len(message.data)
        assert (mcap_counts, mcap_sizes) == (counts, sizes), src.name


def test_ros1_bag_stays_ros1_and_protobuf_stays_protobuf(tmp_path: Path) -> None:
    pb = tmp_path / "pb.mcap"
    simulate(
        SimulateConfig(
            out=pb, scenario=CorridorScenario(seconds=1.0, fps=5.0), format="mcap-protobuf"
        )
    )
    sources = [pb]
    if (EXTERNAL / "roboto_tiny_images.bag").exists():
        sources.append(EXTERNAL / "roboto_tiny_images.bag")
    for src in sources:
        out = tmp_path / f"{src.stem}_copy.mcap"
        _convert(src, out)
        with open_log(src) as a, open_log(out) as b:
            assert a.encodings == b.encodings
            assert [c.topic for c in a.topics()] == [c.topic for c in b.topics()]
            assert [(m.topic, m.log_time_ns, m.data) for m in a.messages()] == [
                (m.topic, m.log_time_ns, m.data) for m in b.messages()
            ]
        with out.open("rb") as f:
            profile = make_reader(f).get_header().profile
        assert profile == ("ros1" if src.suffix == ".bag" else "")


def test_topic_and_time_selection(ros2_inputs: list[Path], tmp_path: Path) -> None:
    src = ros2_inputs[0]
    out = tmp_path / "cut.mcap"
    _convert(src, out, "--topic", "/odom", "--start", "0.2", "--end", "0.6")
    with open_log(src) as log:
        start = log.start_ns
    with open_log(out) as log:
        stamps = [m.log_time_ns for m in log.messages()]
        assert [t.topic for t in log.topics()] == ["/odom"]
    assert stamps and all(start + 0.2e9 <= s <= start + 0.6e9 for s in stamps)
    assert len(stamps) == 21  # 50 Hz odometry over 0.4 s, both ends included


def test_refuses_existing_output_and_unknown_topic_in_one_line(
    ros2_inputs: list[Path], tmp_path: Path
) -> None:
    src = ros2_inputs[0]
    out = tmp_path / "o.mcap"
    out.write_bytes(b"keep")
    result = CliRunner().invoke(main, ["convert", str(src), str(out)])
    assert result.exit_code == 1 and "already exists (use --force" in result.output
    assert out.read_bytes() == b"keep"
    result = CliRunner().invoke(main, ["convert", str(src), str(out), "--force", "--topic", "/x"])
    assert result.exit_code == 1
    assert result.output.strip().splitlines() == [
        f"Error: {src}: --topic '/x' is not in the log (topics: /camera/camera_info, "
        "/camera/image_raw, /odom, /tf_static)"
    ]
    assert out.read_bytes() == b"keep" and not Path(f"{out}.partial").exists()
    _convert(src, out, "--force")
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"


METADATA = [
    ("calibration", {"camera": "left", "fx": "480.0"}),
    ("ratkf", {"config": "{}"}),  # convert copies every record, whatever its name
    ("empty", {}),
]
ATTACHMENTS = [
    ("calib.yaml", "text/yaml", 1_700_000_000_000_000_001, 1_600_000_000_000_000_002, b"fx: 1\n"),
    ("blob.bin", "", 2**63 + 7, 0, bytes(range(256)) * 3),
]


def test_metadata_and_attachments_are_copied_whatever_the_selection(
    sample_log: Path,
    tmp_path: Path,
    mcap_with_extras: Callable[..., Path],
    read_mcap_records: Callable[[Path], tuple[list[Any], list[Any]]],
) -> None:
    src = mcap_with_extras(sample_log, tmp_path / "in.mcap", METADATA, ATTACHMENTS)
    metadata, attachments = read_mcap_records(src)
    assert len(metadata) == 4 and attachments == ATTACHMENTS  # ratkf.simulate first
    for args in ([], ["--topic", "/odom", "--start", "1", "--end", "2"]):
        out = tmp_path / f"out{len(args)}.mcap"
        result = CliRunner().invoke(main, ["convert", str(src), str(out), *args])
        assert result.exit_code == 0, result.output
        assert result.output.splitlines()[0].endswith(
            " messages, 2 attachments, 4 metadata records)"
        )
        assert read_mcap_records(out) == (metadata, attachments)
    result = CliRunner().invoke(main, ["convert", str(src), str(out), "--force", "--json"])
    data = json.loads(result.output)
    assert (data["attachments"], data["metadata"], data["messages"]) == (2, 4, 701)


def test_logs_without_records_copy_none(ros2_inputs: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "db3.mcap"
    summary = convert(ConvertConfig(ros2_inputs[0], out))  # sqlite3 storage
    assert (summary.attachments, summary.metadata) == (0, 0)
    with out.open("rb") as f:
        reader = make_reader(f)
        assert list(reader.iter_metadata()) == [] and list(reader.iter_attachments()) == []


def test_reductstore_demo_keeps_its_two_metadata_records(
    tmp_path: Path, read_mcap_records: Callable[[Path], tuple[list[Any], list[Any]]]
) -> None:
    src = EXTERNAL / "reductstore_demo.mcap"
    if not src.exists():
        pytest.skip(f"{EXTERNAL} is absent")
    out = tmp_path / "demo.mcap"
    summary = convert(ConvertConfig(src, out, topics=("/nissan/vehicle_speed",)))
    metadata, attachments = read_mcap_records(src)
    assert [name for name, _m in metadata] == ["rosbag2", "rosbag2"]
    assert (summary.metadata, summary.attachments) == (2, 0)
    assert read_mcap_records(out) == (metadata, attachments)
    assert summary.to_dict()["metadata"] == 2 and summary.messages == 470
