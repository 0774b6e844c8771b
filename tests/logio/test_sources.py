"""Pose sources, intrinsics files, image layouts and bag errors (issue 3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from rewritten_logs import rewrite_log
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.typesys import Stores, get_typestore

from ratkf_cli.cli import main
from ratkf_cli.config import RunConfig
from ratkf_cli.errors import ConfigError
from ratkf_cli.logio.adapters import MessageError, gray_from_image, pose_from_message
from ratkf_cli.logio.intrinsics import load_intrinsics
from ratkf_cli.pipeline import run
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
SIGMA = (0.005, 0.1)


@pytest.fixture(scope="module")
def corridor(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("sources") / "corridor.mcap"
    simulate(SimulateConfig(out=log, scenario=CorridorScenario(seconds=2.0, fps=10.0)))
    return log


def _map(log: Path, out: Path, **kw: object) -> tuple[np.ndarray, np.ndarray]:
    from test_camera_models import final_map

    run(RunConfig(input_path=log, output_path=out, copy_input=False, **kw))  # type: ignore[arg-type]
    m = final_map(out)
    return m["pos"], m["cov"]


def test_pose_from_a_tf_frame_pair_matches_odometry(corridor: Path, tmp_path: Path) -> None:
    tf_log = tmp_path / "tf_bag"
    rewrite_log(corridor, tf_log, odom=True, tf=True, pose_stamped=True, tf_static=True)
    # /odom, /pose and a dynamic /tf: an error naming the candidates and both flags
    result = CliRunner().invoke(main, ["run", str(tf_log), "-o", str(tmp_path / "x.mcap")])
    assert result.exit_code == 1
    assert "several pose topics (/odom, /pose)" in result.output
    assert "--pose-topic" in result.output and "--pose-tf" in result.output
    ref = _map(corridor, tmp_path / "ref.mcap", pose_sigma=SIGMA)
    got = _map(tf_log, tmp_path / "tf.mcap", pose_sigma=SIGMA, pose_tf=("odom", "base_link"))
    assert np.array_equal(ref[0], got[0]) and np.array_equal(ref[1], got[1])
    # PoseStamped names no child frame: the root of the tf_static tree (base_link) is used
    got = _map(tf_log, tmp_path / "ps.mcap", pose_sigma=SIGMA, pose_topic="/pose")
    assert np.array_equal(ref[0], got[0]) and np.array_equal(ref[1], got[1])


def test_intrinsics_file_replaces_camera_info(corridor: Path, tmp_path: Path) -> None:
    no_info = tmp_path / "no_info_bag"
    rewrite_log(
        corridor,
        no_info,
        odom=True,
        tf=False,
        pose_stamped=False,
        tf_static=True,
        camera_info=False,
    )
    result = CliRunner().invoke(main, ["run", str(no_info), "-o", str(tmp_path / "x.mcap")])
    assert result.exit_code == 1 and "--intrinsics FILE" in result.output
    cam = CorridorScenario().camera_model()
    yaml = tmp_path / "cam.yaml"
    yaml.write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: cam\n"
        f"camera_matrix: {{rows: 3, cols: 3, data: {cam.K.ravel().tolist()}}}\n"
        "distortion_model: plumb_bob\n"
        f"distortion_coefficients: {{rows: 1, cols: 5, data: {cam.D.tolist()}}}\n"
    )
    ref = _map(corridor, tmp_path / "ref.mcap")
    got = _map(no_info, tmp_path / "intr.mcap", intrinsics_path=yaml)
    assert np.array_equal(ref[0], got[0]) and np.array_equal(ref[1], got[1])


def test_kalibr_camchain(tmp_path: Path) -> None:
    chain = tmp_path / "camchain.yaml"
    chain.write_text(
        "cam0:\n  camera_model: pinhole\n  intrinsics: [280.0, 281.0, 320.0, 240.0]\n"
        "  distortion_model: equidistant\n  distortion_coeffs: [0.01, -0.02, 0.003, -0.001]\n"
        "  resolution: [640, 480]\n  rostopic: /cam0/image_raw\n"
        "cam1:\n  camera_model: pinhole\n  intrinsics: [500.0, 500.0, 320.0, 240.0]\n"
        "  distortion_model: radtan\n  distortion_coeffs: [-0.2, 0.05, 0.001, 0.0]\n"
        "  resolution: [640, 480]\n  rostopic: /cam1/image_raw\n"
    )
    cam = load_intrinsics(chain, "/cam1/image_raw")
    assert cam.distortion_model == "plumb_bob" and cam.K[0, 0] == 500.0
    cam = load_intrinsics(chain, "/cam0/image_raw")
    assert cam.is_fisheye and cam.K[1, 1] == 281.0 and cam.D.tolist()[1] == -0.02
    with pytest.raises(ConfigError, match="several cameras"):
        load_intrinsics(chain, "/other")


def _image(encoding: str, array: np.ndarray, pad: int = 0, bigendian: bool = False) -> object:
    h, w = array.shape[:2]
    data = array.astype(array.dtype.newbyteorder(">" if bigendian else "<")).tobytes()
    row = len(data) // h
    rows = [data[i * row : (i + 1) * row] + b"\x00" * pad for i in range(h)]
    return T["sensor_msgs/msg/Image"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="c"
        ),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=int(bigendian),
        step=row + pad,
        data=np.frombuffer(b"".join(rows), dtype=np.uint8),
    )


def test_image_encodings_padding_and_byte_order() -> None:
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (6, 8), dtype=np.uint8)
    assert np.array_equal(gray_from_image(_image("mono8", grey, pad=8)), grey)
    assert np.array_equal(gray_from_image(_image("8UC1", grey, pad=3)), grey)
    rgb = np.repeat(grey[:, :, None], 3, axis=2)
    for enc in ("rgb8", "bgr8", "8UC3"):
        assert np.array_equal(gray_from_image(_image(enc, rgb, pad=4)), grey), enc
    rgba = np.concatenate([rgb, np.full((6, 8, 1), 255, np.uint8)], axis=2)
    for enc in ("rgba8", "bgra8"):
        assert np.array_equal(gray_from_image(_image(enc, rgba)), grey), enc
    wide = grey.astype(np.uint16) << 8
    for bigendian in (False, True):
        for enc in ("mono16", "16UC1"):
            got = gray_from_image(_image(enc, wide, pad=2, bigendian=bigendian))
            # rosbags-image scales mono16 by 255/65535, 16UC1 is shifted: within one level
            diff = np.abs(got.astype(int) - grey.astype(int))
            assert diff.max() <= 1, (enc, bigendian)
    depth = grey.astype(np.float32) / 10
    assert gray_from_image(_image("32FC1", depth)).shape == (6, 8)
    for enc in ("bayer_rggb8", "yuv422", "uyvy", "yuyv"):
        array = grey if enc.startswith("bayer") else np.repeat(grey[:, :, None], 2, axis=2)
        assert gray_from_image(_image(enc, array, pad=2)).shape == (6, 8), enc


def test_transform_stamped_is_a_pose_source() -> None:
    tf = T["geometry_msgs/msg/TransformStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=2, nanosec=5), frame_id="map"
        ),
        child_frame_id="base_link",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=3.0),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    pose = pose_from_message(tf)
    assert (pose.stamp_ns, pose.frame_id, pose.child_frame_id) == (
        2_000_000_005,
        "map",
        "base_link",
    )
    assert pose.position.tolist() == [1.0, 2.0, 3.0] and pose.covariance is None


def test_unindexed_ros1_bag_says_reindex(tmp_path: Path) -> None:
    bag = tmp_path / "u.bag"
    store = get_typestore(Stores.ROS1_NOETIC)
    with Bag1Writer(bag) as writer:
        conn = writer.add_connection("/s", "std_msgs/msg/String", typestore=store)
        msg = store.types["std_msgs/msg/String"](data="x")
        writer.write(conn, 1, store.serialize_ros1(msg, "std_msgs/msg/String"))
    data = bytearray(bag.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)  # an interrupted recording never wrote its index
    bag.write_bytes(bytes(data))
    result = CliRunner().invoke(main, ["info", str(bag)])
    assert result.exit_code == 1
    assert result.output.strip().splitlines() == [
        f"Error: {bag}: ROS 1 bag is not indexed (recording interrupted?); "
        "run 'rosbag reindex u.bag' first"
    ]


def _odometry(cov: np.ndarray, w: float = 1.0) -> object:
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=w),
    )
    twist = T["geometry_msgs/msg/Twist"](
        linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
    )
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=2, nanosec=5), frame_id="odom"
    )
    return T["nav_msgs/msg/Odometry"](
        header=header,
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov.ravel()),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )


def test_pose_covariance_checks_hold_for_repeated_and_changed_covariances() -> None:
    """The PSD check is cached per covariance: repeats and changes are each judged right."""
    good = np.diag([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3])
    bad = good.copy()
    bad[0, 1] = bad[1, 0] = 1.0  # |off-diagonal| >> diagonal: an eigenvalue < 0
    for _ in range(2):  # the second round is answered from the cache
        pose = pose_from_message(_odometry(good))
        assert pose.covariance is not None and np.array_equal(pose.covariance, good)
        with pytest.raises(MessageError) as err:
            pose_from_message(_odometry(bad))
        assert err.value.reason == "pose_bad_covariance"
    assert pose_from_message(_odometry(np.zeros((6, 6)))).covariance is None
    with pytest.raises(MessageError) as err:
        pose_from_message(_odometry(good, w=0.5))
    assert err.value.reason == "pose_bad_quaternion"
    pose = pose_from_message(_odometry(good, w=-1.0))
    assert pose.quat_xyzw.tolist() == [0.0, 0.0, 0.0, -1.0]
