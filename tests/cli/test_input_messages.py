"""Errors that say what the input is and what to do (issue 23, items 3-7)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main


def _error(args: list[str]) -> str:
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    (line,) = [ln for ln in result.output.splitlines() if ln.startswith("Error: ")]
    return line


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Half-second simulated logs: a bare MCAP, a ROS 1 bag and a rosbag2 directory."""
    tmp = tmp_path_factory.mktemp("inputs")
    out = {}
    for name, fmt in (("mcap", "mcap"), ("bag", "bag"), ("rosbag2", "rosbag2-mcap")):
        path = tmp / ("log.bag" if fmt == "bag" else f"log_{name}")
        if fmt == "mcap":
            path = tmp / "log.mcap"
        args = ["simulate", str(path), "--seconds", "0.5", "--format", fmt]
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 0, result.output
        out[name] = path
    return out


@pytest.mark.parametrize("command", [["run", "-o", "OUT"], ["info"], ["convert", "OUT"]])
def test_a_folder_of_separate_logs_points_to_batch(
    logs: dict[str, Path], tmp_path: Path, command: list[str]
) -> None:
    folder = tmp_path / "recordings"
    folder.mkdir()
    shutil.copy(logs["mcap"], folder / "corridor.mcap")
    shutil.copy(logs["mcap"], folder / "warehouse.mcap")
    args = [
        command[0],
        str(folder),
        *[str(tmp_path / "o.mcap") if a == "OUT" else a for a in command[1:]],
    ]
    line = _error(args)
    assert "a folder of 2 separate logs, not a damaged bag" in line
    assert f"ratkf batch {folder}/*.mcap -o OUTDIR" in line
    assert "--on-corrupt skip" not in line


def test_on_corrupt_skip_does_not_read_a_folder_of_logs_as_a_bag(
    logs: dict[str, Path], tmp_path: Path
) -> None:
    folder = tmp_path / "recordings"
    folder.mkdir()
    shutil.copy(logs["mcap"], folder / "corridor.mcap")
    line = _error(["info", str(folder), "--on-corrupt", "skip"])
    assert "a folder of 1 separate log, not a damaged bag" in line


@pytest.mark.parametrize("names", [(), ("rec_0.mcap", "rec_1.mcap")])
def test_a_bag_whose_recorder_died_still_reads_with_skip(
    logs: dict[str, Path], tmp_path: Path, names: tuple[str, ...]
) -> None:
    """Its storage: one file by a rosbag2 library (rosbags here), or files named as
    ``ros2 bag record`` names its splits."""
    bag = tmp_path / "bag"
    shutil.copytree(logs["rosbag2"], bag)
    (bag / "metadata.yaml").unlink()
    (storage,) = bag.glob("*.mcap")
    for name in names:
        shutil.copy(storage, bag / name)
    if names:
        storage.unlink()
    assert "--on-corrupt skip" in _error(["info", str(bag)])
    result = CliRunner().invoke(main, ["info", str(bag), "--on-corrupt", "skip", "--json"])
    assert result.exit_code == 0, result.output


def test_pose_topic_without_a_header_says_it_has_no_timestamp(
    logs: dict[str, Path], tmp_path: Path
) -> None:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    pose_type = store.types["geometry_msgs/msg/Pose"]

    from mcap.reader import make_reader
    from mcap.writer import Writer

    # a copy of the log with one geometry_msgs/Pose (no header) on /robot_pose
    with logs["mcap"].open("rb") as f:
        records = list(make_reader(f).iter_messages())
    withpose = tmp_path / "withpose.mcap"
    with withpose.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="ratkf-tests")
        ids: dict[int, int] = {}
        schemas: dict[int, int] = {}
        for schema, channel, message in records:
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, "ros2msg", schema.data)
            if channel.id not in ids:
                ids[channel.id] = writer.register_channel(channel.topic, "cdr", schemas[schema.id])
            writer.add_message(ids[channel.id], message.log_time, message.data, message.log_time)
        text, _ = store.generate_msgdef("geometry_msgs/msg/Pose", ros_version=2)
        sid = writer.register_schema("geometry_msgs/msg/Pose", "ros2msg", text.encode())
        cid = writer.register_channel("/robot_pose", "cdr", sid)
        pose = pose_type(
            position=store.types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
            orientation=store.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        data = bytes(store.serialize_cdr(pose, "geometry_msgs/msg/Pose"))
        writer.add_message(cid, records[0][2].log_time, data, records[0][2].log_time)
        writer.finish()
    line = _error(
        ["run", str(withpose), "-o", str(tmp_path / "o.mcap"), "--pose-topic", "/robot_pose"]
    )
    assert "geometry_msgs/msg/Pose, which has no header and so no timestamp" in line
    assert "--pose-tf" in line


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("bag", "a ROS 1 bag"),
        ("rosbag2", "a rosbag2 bag"),
        ("mcap", "an MCAP log without the 'ratkf' metadata record"),
    ],
)
def test_eval_on_an_input_log_says_run_first(logs: dict[str, Path], name: str, kind: str) -> None:
    log = logs[name]
    line = _error(["eval", str(log), "--truth", f"{log}.truth.json"])
    assert f"this is {kind}, not a ratkf output" in line
    assert f"run `ratkf run {log} -o OUT.mcap` first" in line


def test_run_on_metadata_yaml_suggests_the_directory(logs: dict[str, Path], tmp_path: Path) -> None:
    meta = logs["rosbag2"] / "metadata.yaml"
    line = _error(["run", str(meta), "-o", str(tmp_path / "o.mcap")])
    assert "is the metadata file of a rosbag2 bag" in line
    assert line.endswith(f"give the bag's directory instead: {logs['rosbag2']}")


def test_info_gives_no_rate_for_a_single_message(logs: dict[str, Path]) -> None:
    result = CliRunner().invoke(main, ["info", str(logs["mcap"]), "--json"])
    assert result.exit_code == 0, result.output
    topics = {t["topic"]: t for t in json.loads(result.output)["topics"]}
    assert topics["/tf_static"]["count"] == 1 and topics["/tf_static"]["rate_hz"] is None
    assert topics["/odom"]["rate_hz"] > 10
    text = CliRunner().invoke(main, ["info", str(logs["mcap"])]).output
    (row,) = [ln for ln in text.splitlines() if ln.startswith("/tf_static ")]
    assert row.split()[-1] == "-"
