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
