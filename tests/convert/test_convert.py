"""``ratkf convert``: lossless copies that rosbags and mcap-ros2-support both read (issue 3,
Done-when 5), ROS 1 kept as ros1, protobuf kept as protobuf, atomic write."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from ratkf_cli.cli import main
from ratkf_cli.logio import open_log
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
