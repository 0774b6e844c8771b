"""Every real log written by another tool: ``info`` lists it or fails with one line."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main
from ratkf_cli.logio import open_log
from ratkf_cli.logio.adapters import gray_from_image

EXTERNAL = Path(__file__).resolve().parents[2].parent / "shared" / "external_logs"
NAMES = (
    sorted(p.name for p in EXTERNAL.iterdir() if p.name != "README.md") if EXTERNAL.is_dir() else []
)

#: files that must be refused, with a fragment of the one-line error
REFUSED = {
    "rosbagjs_empty-file.bag": "empty file",
    "rosbag2_mcap_wrong_rmw_test": "wrong_format",
    "rosbag2_sqlite3_wrong_rmw_test": "wrong_format",
}
#: files that must be listed, with a topic each must show
LISTED = {
    "rosbags-rs_test_bag_mcap": "/test/sensor_msgs/image",
    "rosbags-rs_test_bag_sqlite3": "/test/sensor_msgs/image",
    "roboto_tiny_images.bag": "/dvs/image_raw",
    "fiducials_aruco_images.bag": "/raspicam_node/image/compressed",
    "reductstore_demo.mcap": "/nissan/gps/duro/current_pose",
    "rosbagjs_example.bag": "/tf_static",
    "rosbagjs_example-bz2.bag": "/tf_static",
    "rosbagjs_example-lz4.bag": "/tf_static",
    "rosbagjs_example-unsorted-chunks.bag": "foo",
    "rosbag2_mcap_cdr_test": "/test_topic",
    "rosbag2_sqlite3_cdr_test": "/test_topic",
    "roboto_tiny_images_ros1.mcap": "/dvs1/image_raw",
    "rosbagjs_no-messages.bag": "0 messages",
    "rosbag2_empty_bag": "0 messages",
}

pytestmark = pytest.mark.skipif(not EXTERNAL.is_dir(), reason=f"{EXTERNAL} is absent")


@pytest.mark.parametrize("name", NAMES)
def test_info_lists_or_refuses_in_one_line(name: str) -> None:
    result = CliRunner().invoke(main, ["info", str(EXTERNAL / name)])
    assert "Traceback" not in result.output
    if result.exit_code != 0:
        lines = result.output.strip().splitlines()
        assert result.exit_code == 1 and len(lines) == 1, result.output
        assert lines[0].startswith("Error: ") and name in lines[0]
    if name in REFUSED:
        assert result.exit_code == 1 and REFUSED[name] in result.output
    if name in LISTED:
        assert result.exit_code == 0, result.output
        assert LISTED[name] in result.output


@pytest.mark.parametrize(
    ("name", "missing"),
    [
        ("reductstore_demo.mcap", "no camera image topic"),
        ("rosbagjs_example.bag", "no camera image topic"),
        ("roboto_tiny_images.bag", "several camera image topics"),
        ("rosbag2_empty_bag", "no camera image topic"),
        ("rosbagjs_no-messages.bag", "no camera image topic"),
        ("roboto_tiny_images_ros1.mcap", "several camera image topics"),
        ("rosbagjs_example-bz2.bag", "no camera image topic"),
        ("rosbagjs_example-lz4.bag", "no camera image topic"),
        ("rosbag2_mcap_cdr_test", "no camera image topic"),
        ("rosbags-rs_test_bag_mcap", "several camera image topics"),
        ("rosbagjs_empty-file.bag", "empty file"),
        ("rosbag2_sqlite3_wrong_rmw_test", "wrong_format"),
    ],
)
def test_run_names_the_missing_input(name: str, missing: str, tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    result = CliRunner().invoke(main, ["run", str(EXTERNAL / name), "-o", str(out), "-q"])
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and missing in lines[0]
    assert not out.exists() and not Path(f"{out}.partial").exists()


def test_run_without_pose_names_the_pose(tmp_path: Path) -> None:
    log = EXTERNAL / "roboto_tiny_images.bag"
    out = tmp_path / "out.mcap"
    args = ["run", str(log), "-o", str(out), "--camera-topic", "/dvs/image_raw", "-q"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1
    assert "CameraInfo" in result.output or "pose" in result.output


def test_fiducials_bag_without_pose_says_pose(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        main, ["run", str(EXTERNAL / "fiducials_aruco_images.bag"), "-o", str(tmp_path / "o.mcap")]
    )
    assert result.exit_code == 1
    assert result.output.startswith("Error: ") and "no pose topic" in result.output


def test_synthetic_images_with_short_data_are_counted_skips() -> None:
    from ratkf_cli.logio.adapters import MessageError

    with open_log(EXTERNAL / "rosbags-rs_test_bag_mcap") as log:
        images = [log.decode(m) for m in log.messages(["/test/sensor_msgs/image"])]
        jpegs = [log.decode(m) for m in log.messages(["/test/sensor_msgs/compressed_image"])]
    # the file's Image holds 30 bytes for 640x480 rgb8, its CompressedImage a 10-byte header
    reasons = []
    for msg in images + jpegs:
        with pytest.raises(MessageError) as err:
            gray_from_image(msg)
        reasons.append(err.value.reason)
    assert reasons == ["bad_image_size", "bad_image_size", "bad_image", "bad_image"]


def test_real_jpeg_decodes_to_grey() -> None:
    with open_log(EXTERNAL / "fiducials_aruco_images.bag") as log:
        (msg,) = [log.decode(m) for m in log.messages(["/raspicam_node/image/compressed"])]
    gray = gray_from_image(msg)
    assert gray.shape == (960, 1280) and gray.dtype.name == "uint8" and gray.std() > 10


def test_ros1_mono8_images_decode() -> None:
    with open_log(EXTERNAL / "roboto_tiny_images.bag") as log:
        shapes = {gray_from_image(log.decode(m)).shape for m in log.messages(["/dvs/image_raw"])}
    assert shapes == {(260, 346)}


def test_every_external_log_is_covered() -> None:
    covered = set(REFUSED) | set(LISTED)
    assert set(NAMES) <= covered, sorted(set(NAMES) - covered)


def test_info_json_of_every_readable_log() -> None:
    import json

    for name in LISTED:
        result = CliRunner().invoke(main, ["info", str(EXTERNAL / name), "--json"])
        assert result.exit_code == 0, (name, result.output)
        doc = json.loads(result.output)
        assert doc["container"] in ("rosbag1", "rosbag2", "mcap") and "tf_tree" in doc


def test_info_shows_camera_info_and_dynamic_tf() -> None:
    out = CliRunner().invoke(main, ["info", str(EXTERNAL / "fiducials_aruco_images.bag")]).output
    assert "camera info /raspicam_node/camera_info: 1280x960 plumb_bob fx" in out
    out = CliRunner().invoke(main, ["info", str(EXTERNAL / "rosbagjs_example.bag")]).output
    assert "world -> turtle1 (dynamic x1344, /tf)" in out
    assert "turtle1 -> carrot (static, /tf_static)" in out


def test_ros1_bag_and_its_ros1_mcap_give_identical_images() -> None:
    """Done-when 2: message for message, the same arrays."""
    import numpy as np

    with (
        open_log(EXTERNAL / "roboto_tiny_images.bag") as bag,
        open_log(EXTERNAL / "roboto_tiny_images_ros1.mcap") as mcap,
    ):
        assert (bag.profile, mcap.profile) == ("ros1", "ros1")
        assert bag.topics() == mcap.topics()
        a = [(m.topic, m.log_time_ns, gray_from_image(bag.decode(m))) for m in bag.messages()]
        b = [(m.topic, m.log_time_ns, gray_from_image(mcap.decode(m))) for m in mcap.messages()]
    assert len(a) == len(b) == 7
    for (ta, sa, ia), (tb, sb, ib) in zip(a, b, strict=True):
        assert (ta, sa) == (tb, sb) and ia.shape == (260, 346) and np.array_equal(ia, ib)


def test_ros1_copies_convert_to_cdr_that_decodes() -> None:
    """ROS 1 messages with headers become CDR of the ROS 2 definitions (Header without seq)."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with open_log(EXTERNAL / "rosbagjs_example.bag") as log:
        for raw in log.messages(["/tf_static"]):
            msg = store.deserialize_cdr(log.to_cdr(raw), raw.msgtype)
            assert msg.transforms[0].child_frame_id == "carrot"
