"""The written log: readable by rosbags and mcap-ros2, right counts, fields and covariances."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation
from simulate_helpers import SimLog

from ratkf_cli.simulate import CorridorScenario, Renderer, SimulateConfig, simulate

TOPICS = {
    "/camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/odom": "nav_msgs/msg/Odometry",
    "/tf_static": "tf2_msgs/msg/TFMessage",
}


def _ns(t: Any) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def _read_all(path: Path) -> list[tuple[str, int, Any]]:
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        return [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]


def test_anyreader_topics_and_counts(short_log: SimLog) -> None:
    sc = short_log.config.scenario
    with AnyReader([short_log.path]) as reader:
        found = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    assert {t: m for t, (m, _) in found.items()} == TOPICS
    assert found["/camera/image_raw/compressed"][1] == round(sc.fps * sc.seconds) == 20
    assert found["/camera/camera_info"][1] == 20
    assert found["/odom"][1] == round(sc.odom_rate_hz * sc.seconds) == 100
    assert found["/tf_static"][1] == 1
    assert short_log.summary.frames == 20 and short_log.summary.odometry == 100


def test_log_time_equals_header_stamp(short_log: SimLog) -> None:
    msgs = _read_all(short_log.path)
    times = [t for _, t, _ in msgs]
    assert times == sorted(times)
    assert times[0] == 1_700_000_000 * 10**9
    for topic, t, msg in msgs:
        if topic == "/tf_static":
            assert all(_ns(tf.header.stamp) == t for tf in msg.transforms)
        else:
            assert _ns(msg.header.stamp) == t
    image_stamps = [t for topic, t, _ in msgs if topic.endswith("compressed")]
    assert image_stamps == short_log.truth.image_stamps_ns.tolist()
    odom_stamps = np.array([t for topic, t, _ in msgs if topic == "/odom"])
    # Every image lies strictly inside the odometry time range.
    assert odom_stamps[0] < image_stamps[0] and image_stamps[-1] < odom_stamps[-1]


def test_mcap_ros2_decoder_reads_every_message(short_log: SimLog) -> None:
    with short_log.path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        decoded = list(reader.iter_decoded_messages())
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    assert summary is not None
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    assert len(decoded) == 1 + 100 + 20 + 20
    for schema, channel, message, ros_msg in decoded:
        assert schema.name == TOPICS[channel.topic]
        if channel.topic != "/tf_static":
            assert _ns(ros_msg.header.stamp) == message.log_time == message.publish_time
    meta = metadata["ratkf.simulate"]
    assert meta["seed"] == "7" and meta["scenario"] == "corridor"
    assert meta["truth_file"] == "short.mcap.truth.json"


def test_camera_info_fields(short_log: SimLog) -> None:
    cam = short_log.config.scenario.camera_model()
    infos = [m for topic, _, m in _read_all(short_log.path) if topic == "/camera/camera_info"]
    K = np.array([[480.0, 0.0, 319.5], [0.0, 480.0, 239.5], [0.0, 0.0, 1.0]])
    for info in infos:
        assert info.header.frame_id == "camera_optical_frame"
        assert (info.width, info.height) == (640, 480)
        assert info.distortion_model == "plumb_bob"
        np.testing.assert_array_equal(info.d, [-0.25, 0.08, 0.0005, -0.0003, 0.0])
        np.testing.assert_array_equal(info.k.reshape(3, 3), K)
        np.testing.assert_array_equal(info.r.reshape(3, 3), np.eye(3))
        np.testing.assert_array_equal(info.p.reshape(3, 4), np.hstack([K, np.zeros((3, 1))]))
    np.testing.assert_array_equal(short_log.truth.camera.K, cam.K)
    np.testing.assert_array_equal(short_log.truth.camera.D, cam.D)


def test_odometry_covariance_and_twist(short_log: SimLog) -> None:
    sc = short_log.config.scenario
    assert isinstance(sc, CorridorScenario)
    sp, sr = 0.005, math.radians(0.1)
    expected = np.diag([sp**2] * 3 + [sr**2] * 3)
    odoms = [(t, m) for topic, t, m in _read_all(short_log.path) if topic == "/odom"]
    stamps = np.array([t for t, _ in odoms], dtype=np.int64)
    linear, angular = sc.base_twists(stamps)
    for j, (_, m) in enumerate(odoms):
        assert m.header.frame_id == "odom" and m.child_frame_id == "base_link"
        np.testing.assert_array_equal(m.pose.covariance.reshape(6, 6), expected)
        tw = m.twist.twist
        np.testing.assert_allclose([tw.linear.x, tw.linear.y, tw.linear.z], linear[j], atol=1e-12)
        np.testing.assert_allclose(
            [tw.angular.x, tw.angular.y, tw.angular.z], angular[j], atol=1e-12
        )
    # The twist is the derivative of the true pose (central differences).
    poses = sc.base_poses(np.array([stamps[10] - 1000, stamps[10] + 1000], dtype=np.int64))
    vel_w = (poses.translation[1] - poses.translation[0]) / 2e-6
    yaw = poses.rotation.as_euler("zyx")[:, 0]
    rot = sc.base_poses(stamps[10:11]).rotation
    np.testing.assert_allclose(rot.inv().apply(vel_w)[0], linear[10], atol=1e-6)
    np.testing.assert_allclose((yaw[1] - yaw[0]) / 2e-6, angular[10, 2], atol=1e-6)
    assert 0.45 < np.linalg.norm(linear, axis=1).mean() < 0.55


def test_tf_static_chain(short_log: SimLog) -> None:
    (tf_msg,) = [m for topic, _, m in _read_all(short_log.path) if topic == "/tf_static"]
    links = [(t.header.frame_id, t.child_frame_id) for t in tf_msg.transforms]
    assert links == [("base_link", "camera_link"), ("camera_link", "camera_optical_frame")]
    rots, trans = [], []
    for t in tf_msg.transforms:
        q = t.transform.rotation
        rots.append(Rotation.from_quat([q.x, q.y, q.z, q.w]))
        v = t.transform.translation
        trans.append(np.array([v.x, v.y, v.z]))
    q_opt = rots[1].as_quat()
    np.testing.assert_allclose(q_opt * np.sign(q_opt[3]), [-0.5, 0.5, -0.5, 0.5], atol=1e-12)
    np.testing.assert_allclose(trans[1], 0.0)
    # Optical z is camera_link x, optical x is -y, optical y is -z.
    np.testing.assert_allclose(rots[1].as_matrix(), [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-12)
    np.testing.assert_allclose(rots[0].as_euler("zyx", degrees=True), [40.0, 0, 0], atol=1e-9)
    # The chain composed from the log equals the truth file's base -> camera extrinsic.
    chain_rot = rots[0] * rots[1]
    chain_t = rots[0].apply(trans[1]) + trans[0]
    ext = short_log.truth.document["extrinsics"]["base_to_camera"]
    np.testing.assert_allclose(chain_t, ext["translation"], atol=1e-12)
    assert (chain_rot.inv() * Rotation.from_quat(ext["quat_xyzw"])).magnitude() < 1e-12
    # And odom -> base (truth) composed with it gives the truth camera pose.
    sc = short_log.config.scenario
    s = short_log.truth.image_stamps_ns[:3]
    base = sc.base_poses(s)
    cam = short_log.truth.camera_poses(s)
    np.testing.assert_allclose(
        base.rotation.apply(chain_t) + base.translation, cam.translation, atol=1e-12
    )


def test_raw_images_are_the_rendering(raw_log: SimLog) -> None:
    msgs = _read_all(raw_log.path)
    topics = {topic for topic, _, _ in msgs}
    assert "/camera/image_raw" in topics and "/camera/image_raw/compressed" not in topics
    images = [m for topic, _, m in msgs if topic == "/camera/image_raw"]
    assert len(images) == 5
    sc = raw_log.config.scenario
    renderer = Renderer(sc.textured_scene(), sc.camera_model(), sc.render_settings())
    poses = sc.camera_poses(sc.image_stamps_ns())
    for k, msg in enumerate(images):
        assert msg.encoding == "mono8" and msg.step == 640
        img = msg.data.reshape(msg.height, msg.width)
        ref = renderer.render(poses.rotation[k].as_matrix(), poses.translation[k], k)
        np.testing.assert_array_equal(img, ref)


def test_jpeg_decodes_to_the_rendering(short_log: SimLog) -> None:
    msgs = [m for topic, _, m in _read_all(short_log.path) if topic.endswith("compressed")]
    assert msgs[0].format == "mono8; jpeg compressed mono8"
    img = cv2.imdecode(msgs[0].data, cv2.IMREAD_UNCHANGED)
    assert img is not None and img.shape == (480, 640) and img.dtype == np.uint8
    sc = short_log.config.scenario
    renderer = Renderer(sc.textured_scene(), sc.camera_model(), sc.render_settings())
    pose = sc.camera_poses(sc.image_stamps_ns()[:1])
    ref = renderer.render(pose.rotation[0].as_matrix(), pose.translation[0], 0)
    # Quality-90 JPEG of a noisy image: within a few grey levels on average.
    assert np.abs(img.astype(float) - ref).mean() < 4.0


@pytest.mark.parametrize("fmt", ["mcap", "rosbag2-mcap", "db3"])
def test_same_seed_same_bytes(tmp_path: Path, fmt: str) -> None:
    def run(folder: str, seed: int) -> dict[str, bytes]:
        root = tmp_path / folder
        root.mkdir()
        cfg = SimulateConfig(
            out=root / "log", scenario=CorridorScenario(seconds=0.3, seed=seed), format=fmt
        )
        simulate(cfg)
        return {
            str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
        }

    a, b, c = run("a", 5), run("b", 5), run("c", 6)
    assert a == b
    assert set(a) == set(c)
    assert any(a[k] != c[k] for k in a if k != "log.truth.json")
    assert not any(name.endswith(".partial") for name in a)


def test_rosbag2_directory_opens(tmp_path: Path) -> None:
    out = tmp_path / "bag"
    simulate(SimulateConfig(out=out, scenario=CorridorScenario(seconds=0.2), format="db3"))
    assert (out / "metadata.yaml").is_file() and (out / "bag.db3").is_file()
    with AnyReader([out]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert counts == {
        "/tf_static": 1,
        "/odom": 10,
        "/camera/camera_info": 2,
        "/camera/image_raw/compressed": 2,
    }
    assert qos["/tf_static"][0].durability.name == "TRANSIENT_LOCAL"
    assert not list(tmp_path.glob(".*"))  # no staging directory left behind
