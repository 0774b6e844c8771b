"""A single bad message is skipped and counted per reason; the rest of the log is used."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ratkf_cli.cli import main

from .logtools import rewrite_log, stamp_of, with_stamp

IMAGE = "/camera/image_raw/compressed"
RAW_IMAGE = "/camera/image_raw"
INFO = "/camera/camera_info"
ODOM = "/odom"
FAST = ["--max-features", "60", "--no-copy-input", "--json"]


@pytest.fixture(scope="module")
def raw_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("raw") / "raw.mcap"
    result = CliRunner().invoke(main, ["simulate", str(out), "--seconds", "3", "--raw-images"])
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def jpeg_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("jpeg") / "jpeg.mcap"
    result = CliRunner().invoke(main, ["simulate", str(out), "--seconds", "3"])
    assert result.exit_code == 0, result.output
    return out


def _run(log: Path, tmp_path: Path, *flags: str) -> dict[str, Any]:
    result = CliRunner().invoke(
        main, ["run", str(log), "-o", str(tmp_path / "o.mcap"), *FAST, *flags]
    )
    assert result.exit_code == 0, result.output
    assert "Traceback" not in result.output
    return json.loads(result.output)


def _last_input_status(out: Path) -> dict[str, str]:
    """Skip counts of the ``ratkf/input`` status in the last ``/diagnostics`` message."""
    with out.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        last = None
        for _, _, _, decoded in reader.iter_decoded_messages(topics=["/diagnostics"]):
            last = decoded
    assert last is not None
    (status,) = [s for s in last.status if s.name == "ratkf/input"]
    assert status.level == 1
    return {kv.key: kv.value for kv in status.values}


def _set(topic: str, index: int, change: Callable[[Any], Any]) -> Callable[[str, int, Any], Any]:
    def mutate(t: str, i: int, msg: Any) -> Any:
        return change(msg) if (t == topic and i == index) else msg

    return mutate


def _short_data(msg: Any) -> Any:
    msg.data = msg.data[: len(msg.data) // 2]
    return msg


def _encoding(msg: Any) -> Any:
    msg.encoding = "weird_encoding"
    return msg


def _garbage_jpeg(msg: Any) -> Any:
    msg.data = np.frombuffer(b"\xff\xd8\xff\xe0" + b"\x00" * 200, dtype=np.uint8).copy()
    return msg


def _cut_jpeg(msg: Any) -> Any:
    msg.data = msg.data[: len(msg.data) * 6 // 10].copy()
    return msg


def _garbage_cdr(msg: Any) -> bytes:
    return b"\x00\x01\x00\x00\x07"  # a CDR header, then too little for any field


def _zero_focal(msg: Any) -> Any:
    msg.k = np.zeros(9)
    return msg


def _nan_focal(msg: Any) -> Any:
    k = msg.k.copy()
    k[0] = np.nan
    msg.k = k
    return msg


def _nan_pose(msg: Any) -> Any:
    msg.pose.pose.position.x = float("nan")
    return msg


def _inf_pose(msg: Any) -> Any:
    msg.pose.pose.position.z = float("inf")
    return msg


def _zero_quat(msg: Any) -> Any:
    q = msg.pose.pose.orientation
    q.x = q.y = q.z = q.w = 0.0
    return msg


def _long_quat(msg: Any) -> Any:
    q = msg.pose.pose.orientation
    q.x, q.y, q.z, q.w = 2 * q.x, 2 * q.y, 2 * q.z, 2 * q.w
    return msg


CASES = [
    ("raw", RAW_IMAGE, 5, _short_data, "bad_image_size"),
    ("raw", RAW_IMAGE, 5, _encoding, "bad_image_encoding"),
    ("jpeg", IMAGE, 5, _garbage_jpeg, "bad_image"),
    ("jpeg", INFO, 0, _zero_focal, "bad_camera_info"),
    ("jpeg", INFO, 0, _garbage_cdr, "undecodable"),
    ("jpeg", ODOM, 40, _garbage_cdr, "undecodable"),
    ("jpeg", INFO, 0, _nan_focal, "bad_camera_info"),
    ("jpeg", ODOM, 40, _nan_pose, "pose_nonfinite"),
    ("jpeg", ODOM, 40, _inf_pose, "pose_nonfinite"),
    ("jpeg", ODOM, 40, _zero_quat, "pose_bad_quaternion"),
    ("jpeg", ODOM, 40, _long_quat, "pose_bad_quaternion"),
]


@pytest.mark.parametrize(
    ("which", "topic", "index", "change", "reason"),
    CASES,
    ids=[f"{c[4]}-{c[3].__name__}" for c in CASES],
)
def test_one_bad_message_is_one_counted_skip(
    request: pytest.FixtureRequest,
    tmp_path: Path,
    which: str,
    topic: str,
    index: int,
    change: Callable[[Any], Any],
    reason: str,
) -> None:
    src = request.getfixturevalue(f"{which}_log")
    bad = tmp_path / "bad.mcap"
    rewrite_log(src, bad, _set(topic, index, change))
    summary = _run(bad, tmp_path)
    assert summary["skipped"] == {reason: 1}, summary["skipped"]
    assert topic in summary["first_skip"][reason]
    assert _last_input_status(tmp_path / "o.mcap") == {reason: "1"}
    # images wait for a valid CameraInfo, so a bad first one costs no image
    expected_images = 29 if topic in (IMAGE, RAW_IMAGE) else 30
    assert summary["images_processed"] == expected_images


def test_a_jpeg_cut_short_is_skipped_before_libjpeg_sees_it(
    jpeg_log: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.mcap"
    rewrite_log(jpeg_log, bad, _set(IMAGE, 5, _cut_jpeg))
    capfd.readouterr()
    summary = _run(bad, tmp_path)
    assert summary["skipped"] == {"bad_image": 1}
    assert "without its end-of-image marker" in summary["first_skip"]["bad_image"]
    # libjpeg would print "Corrupt JPEG data: premature end of data segment" on fd 2
    assert "JPEG" not in capfd.readouterr().err


def test_no_usable_image_names_the_skip_behind_it(jpeg_log: Path, tmp_path: Path) -> None:
    """The one /tf_static does not decode: every image lacks its camera mount."""
    bad = tmp_path / "bad.mcap"
    rewrite_log(jpeg_log, bad, _set("/tf_static", 0, _garbage_cdr))
    result = CliRunner().invoke(main, ["run", str(bad), "-o", str(tmp_path / "o.mcap"), *FAST])
    assert result.exit_code == 1
    (line,) = result.output.strip().splitlines()
    assert "skipped as no_extrinsic" in line
    assert "also skipped: 1 undecodable (first undecodable: " in line and "/tf_static" in line


def test_time_going_backwards_and_duplicates(jpeg_log: Path, tmp_path: Path) -> None:
    stamps: dict[tuple[str, int], int] = {}

    def mutate(topic: str, i: int, msg: Any) -> Any:
        if topic in (IMAGE, ODOM):
            stamps[(topic, i)] = stamp_of(msg)
        if topic == IMAGE and i == 10:
            return with_stamp(msg, stamps[(IMAGE, 7)])  # backwards
        if topic == IMAGE and i == 20:
            return with_stamp(msg, stamps[(IMAGE, 19)])  # duplicate
        if topic == ODOM and i == 60:
            return with_stamp(msg, stamps[(ODOM, 50)])  # backwards
        if topic == ODOM and i == 90:
            return with_stamp(msg, stamps[(ODOM, 89)])  # duplicate
        return msg

    bad = tmp_path / "bad.mcap"
    rewrite_log(jpeg_log, bad, mutate)
    summary = _run(bad, tmp_path)
    assert summary["skipped"] == {
        "image_out_of_order": 1,
        "image_duplicate": 1,
        "pose_out_of_order": 1,
        "pose_duplicate": 1,
    }
    assert summary["images_processed"] == 28


def test_a_pose_gap_longer_than_the_limit_skips_the_images_inside(
    jpeg_log: Path, tmp_path: Path
) -> None:
    # odometry at 50 Hz: dropping 60 messages leaves a 1.22 s gap
    bad = tmp_path / "gap.mcap"
    rewrite_log(jpeg_log, bad, lambda t, i, m: None if (t == ODOM and 40 <= i < 100) else m)
    summary = _run(bad, tmp_path, "--max-pose-gap", "0.5")
    gap = summary["skipped"]["pose_gap"]
    assert 11 <= gap <= 13, summary["skipped"]
    assert summary["images_processed"] == 30 - gap
    # a larger limit interpolates across the same gap
    assert "pose_gap" not in _run(bad, tmp_path, "--max-pose-gap", "2", "--force")["skipped"]


def test_no_camera_mount_names_the_missing_chain(jpeg_log: Path, tmp_path: Path) -> None:
    bad = tmp_path / "no_tf.mcap"
    rewrite_log(jpeg_log, bad, lambda t, i, m: None if t == "/tf_static" else m)
    result = CliRunner().invoke(main, ["run", str(bad), "-o", str(tmp_path / "o.mcap"), *FAST])
    assert result.exit_code == 1
    (line,) = result.output.strip().splitlines()
    assert line.startswith(f"Error: {bad}: no image could be used (30 skipped as no_extrinsic")
    assert "no /tf_static chain from 'base_link' to 'camera_optical_frame'" in line
    assert "--extrinsics" in line
