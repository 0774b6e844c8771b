"""The output contract: every topic decodes independently of rosbags and equals the inputs."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from output_helpers import STAMP_NS, make_frame, random_table
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from ratkf_cli.errors import LogWriteError
from ratkf_cli.estimation.records import (
    STATUS_DIVERGED,
    STATUS_LOST,
    STATUS_TRACKED,
    FrameCounts,
    LandmarkTable,
)
from ratkf_cli.output import (
    CLOUD_DTYPE,
    FrameOutput,
    MethodFrame,
    OutputWriter,
    TrackOverlay,
    ellipsoids,
    output_typestore,
    schema_text,
)

EXPECTED_SCHEMAS = {
    "/ratkf/{m}/landmarks": "ratkf_msgs/msg/LandmarkArray",
    "/ratkf/{m}/map": "ratkf_msgs/msg/LandmarkArray",
    "/ratkf/{m}/retired": "ratkf_msgs/msg/LandmarkArray",
    "/ratkf/{m}/diagnostics": "ratkf_msgs/msg/FrameDiagnostics",
    "/ratkf/{m}/cloud": "sensor_msgs/msg/PointCloud2",
    "/ratkf/{m}/ellipsoids": "visualization_msgs/msg/MarkerArray",
    "/ratkf/tracks": "foxglove_msgs/msg/ImageAnnotations",
    "/ratkf/camera_pose": "geometry_msgs/msg/PoseStamped",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
METHODS = ("rational", "idp-rational")


def read_all(path: Path) -> dict[str, list[tuple[str, int, int, Any]]]:
    """``{topic: [(schema name, log_time, publish_time, decoded message), ...]}`` via mcap_ros2."""
    out: dict[str, list[tuple[str, int, int, Any]]] = defaultdict(list)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            assert schema is not None
            assert schema.encoding == "ros2msg"
            assert channel.message_encoding == "cdr"
            out[channel.topic].append(
                (schema.name, message.log_time, message.publish_time, decoded)
            )
    return dict(out)


def assert_all_finite(obj: Any, where: str = "msg") -> None:
    """Recursively check that no float of a decoded message is NaN or infinite."""
    if isinstance(obj, float):
        assert math.isfinite(obj), where
    elif isinstance(obj, (list, tuple)):
        for i, item in enumerate(obj):
            assert_all_finite(item, f"{where}[{i}]")
    elif isinstance(obj, (str, bytes, int, bool)) or obj is None:
        return
    else:
        for name in obj.__slots__:  # mcap_ros2's dynamic message classes
            assert_all_finite(getattr(obj, name), f"{where}.{name}")


def to_ns(time: Any) -> int:
    return time.sec * 1_000_000_000 + time.nanosec


def assert_landmarks_equal(decoded: list[Any], table: LandmarkTable) -> None:
    assert len(decoded) == len(table)
    ids = np.array([lm.id for lm in decoded], dtype=np.uint64)
    np.testing.assert_array_equal(ids, table.ids)
    pos = np.array([[lm.position.x, lm.position.y, lm.position.z] for lm in decoded])
    np.testing.assert_array_equal(pos, table.positions_xyz)
    cov = np.array([lm.covariance for lm in decoded]).reshape(-1, 3, 3)
    np.testing.assert_array_equal(cov, table.covariances)  # row-major
    np.testing.assert_array_equal([lm.status for lm in decoded], table.status)
    np.testing.assert_array_equal([lm.sightings for lm in decoded], table.sightings)
    np.testing.assert_array_equal([lm.updates for lm in decoded], table.updates)
    np.testing.assert_array_equal([to_ns(lm.first_stamp) for lm in decoded], table.first_stamp_ns)
    uv = np.array([[lm.first_u, lm.first_v] for lm in decoded], dtype=np.float32)
    np.testing.assert_array_equal(uv, table.first_uv)
    np.testing.assert_array_equal([lm.last_r for lm in decoded], table.last_r)
    np.testing.assert_array_equal([lm.nis for lm in decoded], table.nis)


@pytest.fixture
def written(tmp_path: Path, rng: np.random.Generator) -> tuple[Path, list[FrameOutput]]:
    """An output with three frames: maps at the first and last only."""
    path = tmp_path / "out.mcap"
    frames = [
        make_frame(rng, STAMP_NS + i * 50_000_000, methods=METHODS, with_map=i != 1)
        for i in range(3)
    ]
    for frame in frames:  # every other landmark converged (sigma well below 2 % of depth)
        for result in frame.methods:
            if result.map is not None:
                result.map.covariances[::2] *= 1e-6
    with OutputWriter(path, metadata={"input": "in.bag", "version": "0.1.0"}) as writer:
        for frame in frames:
            writer.write_frame(frame)
    return path, frames


def test_every_topic_decodes_with_the_contract_schema(
    written: tuple[Path, list[FrameOutput]],
) -> None:
    path, frames = written
    topics = read_all(path)
    expected = {}
    for pattern, schema in EXPECTED_SCHEMAS.items():
        for method in METHODS:
            expected[pattern.format(m=method)] = schema
    assert set(topics) == set(expected)
    stamps = [f.stamp_ns for f in frames]
    for topic, entries in topics.items():
        assert {name for name, *_ in entries} == {expected[topic]}, topic
        log_times = [log_time for _, log_time, _, _ in entries]
        if topic.endswith(("/map", "/retired", "/cloud", "/ellipsoids")):
            assert log_times == [stamps[0], stamps[2]], topic
        else:
            assert log_times == stamps, topic
        assert all(log == pub for _, log, pub, _ in entries), topic
        for _, log_time, _, msg in entries:
            assert_all_finite(msg, topic)
            header = getattr(msg, "header", None)
            if header is not None:
                assert to_ns(header.stamp) == log_time


def test_landmarks_map_and_frame_diagnostics_equal_the_inputs(
    written: tuple[Path, list[FrameOutput]],
) -> None:
    path, frames = written
    topics = read_all(path)
    for method_index, method in enumerate(METHODS):
        for k, frame in enumerate(frames):
            result = frame.methods[method_index]
            msg = topics[f"/ratkf/{method}/landmarks"][k][3]
            assert msg.method == method
            assert msg.header.frame_id == "odom"
            assert_landmarks_equal(msg.landmarks, result.updated)

            diag = topics[f"/ratkf/{method}/diagnostics"][k][3]
            assert diag.method == method
            assert diag.header.frame_id == "camera_optical_frame"
            counts = result.counts
            for field in ("tracked", "initialized", "updated", "corrected", "rejected"):
                assert getattr(diag, field) == getattr(counts, field)
            assert diag.diverged_total == counts.diverged_total
            assert diag.mean_nis == counts.mean_nis
            assert diag.mean_r == counts.mean_r
            batch = result.batch
            assert [u.landmark_id for u in diag.updates] == batch.landmark_ids.tolist()
            np.testing.assert_array_equal([u.innovation for u in diag.updates], batch.innovation)
            np.testing.assert_array_equal([u.r_dims for u in diag.updates], batch.r_dims)
            for field in ("nis", "r", "depth_before", "depth_after", "sigma_depth", "flags"):
                np.testing.assert_array_equal(
                    [getattr(u, field) for u in diag.updates], getattr(batch, field)
                )
        maps = topics[f"/ratkf/{method}/map"]
        for entry, frame in zip(maps, (frames[0], frames[2]), strict=True):
            table = frame.methods[method_index].map
            assert table is not None
            assert entry[3].header.frame_id == "odom"
            assert_landmarks_equal(entry[3].landmarks, table)
        retired = topics[f"/ratkf/{method}/retired"]
        for entry, frame in zip(retired, (frames[0], frames[2]), strict=True):
            table = frame.methods[method_index].retired
            assert table is not None
            assert entry[3].method == method
            assert_landmarks_equal(entry[3].landmarks, table)


def test_cloud_bytes_decode_to_the_map(written: tuple[Path, list[FrameOutput]]) -> None:
    path, frames = written
    topics = read_all(path)
    table = frames[2].methods[0].map
    assert table is not None
    msg = topics["/ratkf/rational/cloud"][1][3]
    n = len(table)
    assert (msg.height, msg.width) == (1, n)
    assert msg.point_step == CLOUD_DTYPE.itemsize == 28
    assert msg.row_step == 28 * n
    assert msg.is_dense is True
    assert msg.is_bigendian is False
    fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert fields == [
        ("x", 0, 7, 1),
        ("y", 4, 7, 1),
        ("z", 8, 7, 1),
        ("id", 12, 6, 1),
        ("sigma", 16, 7, 1),
        ("status", 20, 2, 1),
        ("rgba", 24, 6, 1),
    ]
    points = np.frombuffer(bytes(msg.data), dtype=CLOUD_DTYPE)
    xyz = np.stack([points["x"], points["y"], points["z"]], axis=1)
    np.testing.assert_array_equal(xyz, table.positions_xyz.astype(np.float32))
    np.testing.assert_array_equal(points["id"], table.ids.astype(np.uint32))
    np.testing.assert_array_equal(points["status"], table.status)
    sigma = np.sqrt(np.linalg.eigvalsh(table.covariances)[:, 2])
    np.testing.assert_allclose(points["sigma"], sigma, rtol=1e-6)
    # packed 0xAARRGGBB: the plots' status colour, opaque once converged, faded before
    converged = ellipsoids.converged_mask(table.positions_xyz, sigma, frames[2].pose.center_w)
    assert 0 < converged.sum() < n
    plot_rgb = {STATUS_TRACKED: 0x1A9E1A, STATUS_LOST: 0x7F7F7F, STATUS_DIVERGED: 0xD62020}
    rgb = [plot_rgb[int(v)] for v in table.status]
    np.testing.assert_array_equal(points["rgba"] & 0xFFFFFF, rgb)
    np.testing.assert_array_equal(points["rgba"] >> 24, np.where(converged, 255, 89))


def test_ellipsoids_recover_the_covariance(written: tuple[Path, list[FrameOutput]]) -> None:
    path, frames = written
    topics = read_all(path)
    candidates = frames[0].methods[1].ellipsoids
    assert candidates is not None
    table = _converged(candidates, frames[0])
    assert 0 < len(table) < len(candidates)  # the selection is exercised
    msg = topics["/ratkf/idp-rational/ellipsoids"][0][3]
    first, *spheres = msg.markers
    assert first.action == 3  # DELETEALL
    assert first.ns == "idp-rational"
    # only the converged landmarks (largest sigma <= 2 % of the distance to the camera)
    sigma = np.sqrt(np.linalg.eigvalsh(table.covariances)[:, 2])
    depth = np.linalg.norm(table.positions_xyz - frames[0].pose.center_w, axis=1)
    drawn = sigma <= 0.02 * depth
    assert 0 < drawn.sum() < len(table)
    assert len(spheres) == drawn.sum()
    colours = {STATUS_TRACKED: (0x1A, 0x9E, 0x1A), STATUS_LOST: (0x7F, 0x7F, 0x7F)}
    colours[STATUS_DIVERGED] = (0xD6, 0x20, 0x20)  # the plots' colours
    for marker, lid, pos, cov, status in zip(
        spheres,
        table.ids[drawn],
        table.positions_xyz[drawn],
        table.covariances[drawn],
        table.status[drawn],
        strict=True,
    ):
        assert marker.type == 2  # SPHERE
        assert marker.action == 0  # ADD
        assert marker.ns == "idp-rational"
        assert marker.id == int(lid)
        assert marker.header.frame_id == "odom"
        assert [marker.pose.position.x, marker.pose.position.y, marker.pose.position.z] == (
            pos.tolist()
        )
        q = marker.pose.orientation
        rotation = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        assert np.linalg.det(rotation) == pytest.approx(1.0)
        half_axes = np.array([marker.scale.x, marker.scale.y, marker.scale.z]) / 6.0
        recovered = rotation @ np.diag(half_axes**2) @ rotation.T
        np.testing.assert_allclose(recovered, cov, rtol=1e-9, atol=1e-12)
        rgb = (marker.color.r, marker.color.g, marker.color.b)
        np.testing.assert_allclose(rgb, np.array(colours[int(status)]) / 255, atol=1e-6)
        assert (marker.lifetime.sec, marker.lifetime.nanosec) == (0, 0)


def test_tracks_pose_tf_and_diagnostics(written: tuple[Path, list[FrameOutput]]) -> None:
    path, frames = written
    topics = read_all(path)
    frame = frames[0]

    annotations = topics["/ratkf/tracks"][0][3]
    assert annotations.circles == [] and annotations.texts == []
    old, born, tails_ann = annotations.points
    assert (old.type, born.type, tails_ann.type) == (1, 1, 4)  # POINTS, POINTS, LINE_LIST
    for ann in (old, born, tails_ann):
        assert to_ns(ann.timestamp) == frame.stamp_ns
        assert ann.outline_colors == []  # compact: one colour per annotation
    is_new = frame.tracks.is_new
    for ann, rows, rgb in ((old, ~is_new, (0.0, 1.0, 0.0)), (born, is_new, (1.0, 0.85, 0.0))):
        uv = np.array([[p.x, p.y] for p in ann.points]).reshape(-1, 2) - 0.5
        np.testing.assert_allclose(uv, frame.tracks.raw_px[rows], rtol=0, atol=1e-4)
        c = ann.outline_color
        assert (c.r, c.g, c.b) == pytest.approx(rgb)
    # each tail: first finite tail pixel -> middle -> current pixel (two segments)
    xy = np.array([[p.x, p.y] for p in tails_ann.points]).reshape(-1, 2, 2) - 0.5
    tails, raw = frame.tracks.tails_px, frame.tracks.raw_px
    expected = []
    for i in range(len(tails)):
        strip = [*tails[i][np.isfinite(tails[i]).all(axis=1)], raw[i]]
        if len(strip) >= 3:
            mid = strip[(len(strip) - 1) // 2]
            expected += [[strip[0], mid], [mid, raw[i]]]
        elif len(strip) == 2:
            expected.append([strip[0], raw[i]])
    np.testing.assert_allclose(xy, np.array(expected).reshape(-1, 2, 2), atol=1e-4)

    quat = Rotation.from_matrix(frame.pose.rotation_wc)
    pose = topics["/ratkf/camera_pose"][0][3]
    assert pose.header.frame_id == "odom"
    p, q = pose.pose.position, pose.pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], frame.pose.center_w)
    assert Rotation.from_quat([q.x, q.y, q.z, q.w]).approx_equal(quat, atol=1e-12)

    (transform,) = topics["/tf"][0][3].transforms
    assert transform.header.frame_id == "odom"
    assert transform.child_frame_id == "camera_optical_frame"
    t, r = transform.transform.translation, transform.transform.rotation
    np.testing.assert_allclose([t.x, t.y, t.z], frame.pose.center_w)
    assert Rotation.from_quat([r.x, r.y, r.z, r.w]).approx_equal(quat, atol=1e-12)

    *statuses, input_status = topics["/diagnostics"][0][3].status
    assert [s.name for s in statuses] == ["ratkf/rational", "ratkf/idp-rational"]
    assert (input_status.name, input_status.level, list(input_status.values)) == (
        "ratkf/input",
        0,
        [],
    )
    for status, result in zip(statuses, frame.methods, strict=True):
        values = {kv.key: kv.value for kv in status.values}
        assert values["diverged_total"] == str(result.counts.diverged_total)
        assert values["tracked"] == str(result.counts.tracked)
        assert values["image_topic"] == "/camera/image_raw"
        assert status.level in (0, 1, 2)


def test_metadata_record_and_rosbags_anyreader(
    written: tuple[Path, list[FrameOutput]],
) -> None:
    path, _ = written
    with path.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        records = list(reader.iter_metadata())
    assert [(r.name, r.metadata) for r in records] == [
        ("ratkf", {"input": "in.bag", "version": "0.1.0"})
    ]
    # rosbags builds its types from the schema records alone (no default typestore).
    with AnyReader([path]) as reader:
        msgtypes = {c.topic: c.msgtype for c in reader.connections}
        assert msgtypes["/ratkf/rational/map"] == "ratkf_msgs/msg/LandmarkArray"
        count = 0
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            count += 1
    assert count == 2 * (3 * 2 + 2 * 4) + 4 * 3


def test_copied_message_round_trips_byte_for_byte(tmp_path: Path) -> None:
    store = output_typestore()
    types = store.types
    stamp = types["builtin_interfaces/msg/Time"](sec=12, nanosec=34)
    image = types["sensor_msgs/msg/Image"](
        header=types["std_msgs/msg/Header"](stamp=stamp, frame_id="cam"),
        height=2,
        width=3,
        encoding="mono8",
        is_bigendian=0,
        step=3,
        data=np.arange(6, dtype=np.uint8),
    )
    data = bytes(store.serialize_cdr(image, "sensor_msgs/msg/Image"))
    # An input schema keeps its own text (comments included), as rosbag2 writes it.
    text = "# a comment from the input\n" + schema_text(store, "sensor_msgs/msg/Image")
    tf_text = "# input /tf\n" + schema_text(store, "tf2_msgs/msg/TFMessage")
    tf_msg = types["tf2_msgs/msg/TFMessage"](transforms=[])
    tf_data = bytes(store.serialize_cdr(tf_msg, "tf2_msgs/msg/TFMessage"))
    path = tmp_path / "out.mcap"
    frame = make_frame(np.random.default_rng(3), methods=("ekf",), n_map=5, n_updated=2)
    with OutputWriter(path, metadata={}) as writer:
        for i in range(3):
            writer.copy_message("/camera/image_raw", "sensor_msgs/msg/Image", text, data, 10 + i)
        writer.copy_message("/tf", "tf2_msgs/msg/TFMessage", tf_text, tf_data, 5, 4)
        writer.write_frame(frame)

    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        image_channels = [c for c in summary.channels.values() if c.topic == "/camera/image_raw"]
        assert len(image_channels) == 1
        assert summary.schemas[image_channels[0].schema_id].data.decode() == text
        image_schemas = [s for s in summary.schemas.values() if s.name == "sensor_msgs/msg/Image"]
        assert len(image_schemas) == 1
        raws = [
            (m.log_time, m.publish_time, m.sequence, m.data)
            for _, c, m in reader.iter_messages(topics=["/camera/image_raw"])
        ]
    assert raws == [(10 + i, 10 + i, i, data) for i in range(3)]

    with AnyReader([path]) as reader:
        connections = [c for c in reader.connections if c.topic == "/camera/image_raw"]
        (got,) = {raw for _, _, raw in reader.messages(connections=connections)}
        assert got == data
        decoded = reader.deserialize(got, "sensor_msgs/msg/Image")
        assert decoded.data.tolist() == list(range(6))
        tf_connections = [c for c in reader.connections if c.topic == "/tf"]
        assert len(tf_connections) == 2  # the input's schema text and the writer's
        for connection, _, raw in reader.messages(connections=tf_connections):
            reader.deserialize(raw, connection.msgtype)


def test_output_namespace_cannot_be_copied(tmp_path: Path) -> None:
    path = tmp_path / "out.mcap"
    with OutputWriter(path, metadata={}) as writer, pytest.raises(LogWriteError) as info:
        writer.copy_message("/ratkf/ekf/map", "std_msgs/msg/String", "string data", b"", 1)
    assert str(info.value) == (
        f"{path}: input topic '/ratkf/ekf/map' is in the output namespace '/ratkf/' "
        "and cannot be copied"
    )


def test_non_finite_rows_are_skipped_and_counted(tmp_path: Path, rng: np.random.Generator) -> None:
    table = random_table(rng, 8)
    table.covariances[:] *= 1e-6  # converged: every finite row is drawn as an ellipsoid
    table.positions_xyz[1, 2] = np.nan
    table.covariances[2, 0, 1] = np.inf
    table.nis[3] = np.nan
    table.positions_xyz[4, 0] = 1e39  # finite in float64, infinite in the float32 cloud
    frame = make_frame(rng, methods=("ekf",), n_map=8, n_updated=4)
    result = frame.methods[0]
    result.batch.depth_after[1] = np.nan
    frame = FrameOutput(
        stamp_ns=frame.stamp_ns,
        world_frame=frame.world_frame,
        camera_frame=frame.camera_frame,
        image_topic=frame.image_topic,
        pose=frame.pose,
        tracks=frame.tracks,
        methods=[
            MethodFrame(
                method="ekf",
                updated=table,
                batch=result.batch,
                counts=FrameCounts(8, 8, 4, 0, 0, 1, float("nan"), float("nan")),
                map=table,
                retired=table,
                cloud=table,
                ellipsoids=table,
            )
        ],
    )
    frame.pose.center_w[:] = 1e6  # far from every landmark: every finite one converged
    frame.tracks.raw_px[0] = np.nan
    path = tmp_path / "out.mcap"
    with OutputWriter(path, metadata={}) as writer:
        writer.write_frame(frame)
        dropped = writer.nonfinite_dropped
    assert dropped == {
        "/ratkf/ekf/landmarks": 3,
        "/ratkf/ekf/map": 3,
        "/ratkf/ekf/retired": 3,
        "/ratkf/ekf/cloud": 4,
        "/ratkf/ekf/ellipsoids": 3,
        "/ratkf/ekf/diagnostics": 3,  # the NaN update row, mean_nis and mean_r
        "/ratkf/tracks": 1,
    }
    topics = read_all(path)
    for entries in topics.values():
        assert_all_finite(entries[0][3])
    kept = [0, 4, 5, 6, 7]
    assert [lm.id for lm in topics["/ratkf/ekf/map"][0][3].landmarks] == table.ids[kept].tolist()
    cloud = topics["/ratkf/ekf/cloud"][0][3]
    points = np.frombuffer(bytes(cloud.data), dtype=CLOUD_DTYPE)
    assert points["id"].tolist() == table.ids[[0, 5, 6, 7]].tolist()
    assert len(topics["/ratkf/ekf/ellipsoids"][0][3].markers) == 1 + 5
    diag = topics["/ratkf/ekf/diagnostics"][0][3]
    assert (diag.mean_nis, diag.mean_r) == (0.0, 1.0)
    assert [u.landmark_id for u in diag.updates] == result.batch.landmark_ids[[0, 2, 3]].tolist()
    status, _input = topics["/diagnostics"][0][3].status
    assert {kv.key: kv.value for kv in status.values}["nonfinite_dropped"] == "19"


@pytest.mark.parametrize(
    ("initialized", "diverged", "level"),
    [(100, 0, 0), (100, 4, 0), (100, 5, 1), (100, 19, 1), (100, 20, 2), (0, 0, 0)],
)
def test_diagnostic_level_follows_the_diverged_fraction(
    tmp_path: Path, rng: np.random.Generator, initialized: int, diverged: int, level: int
) -> None:
    frame = make_frame(rng, methods=("ekf",), with_map=False)
    result = frame.methods[0]
    counts = FrameCounts(0, initialized, 0, 0, 0, diverged, 0.0, 1.0)
    frame = FrameOutput(
        frame.stamp_ns,
        frame.world_frame,
        frame.camera_frame,
        frame.image_topic,
        frame.pose,
        frame.tracks,
        [MethodFrame("ekf", result.updated, result.batch, counts, None)],
    )
    path = tmp_path / "out.mcap"
    with OutputWriter(path, metadata={}) as writer:
        writer.write_frame(frame)
    status, _input = read_all(path)["/diagnostics"][0][3].status
    assert status.level == level
    values = {kv.key: kv.value for kv in status.values}
    assert values["landmarks_total"] == str(initialized)


def test_marker_ids_wrap_to_int32(tmp_path: Path, rng: np.random.Generator) -> None:
    table = random_table(rng, 4)
    table.covariances[:] *= 1e-6  # converged: every row is drawn as an ellipsoid
    ids = np.array([5, 2**31, 2**32 + 5, 2**64 - 1], dtype=np.uint64)
    table = LandmarkTable(ids, *(getattr(table, f) for f in LandmarkTable.__slots__[1:]))
    frame = make_frame(rng, methods=("ekf",), n_map=4, n_updated=0)
    result = frame.methods[0]
    frame.methods[0] = MethodFrame(
        "ekf", result.updated, result.batch, result.counts, table, None, table, table
    )
    frame.pose.center_w[:] = 1e6  # far from every landmark: every one converged
    path = tmp_path / "out.mcap"
    with OutputWriter(path, metadata={}) as writer:
        writer.write_frame(frame)
    topics = read_all(path)
    markers = topics["/ratkf/ekf/ellipsoids"][0][3].markers[1:]
    assert [m.id for m in markers] == [5, -(2**31), 5, -1]
    assert [lm.id for lm in topics["/ratkf/ekf/map"][0][3].landmarks] == ids.tolist()
    points = np.frombuffer(bytes(topics["/ratkf/ekf/cloud"][0][3].data), dtype=CLOUD_DTYPE)
    assert points["id"].tolist() == [5, 2**31, 5, 2**32 - 1]


def test_stamp_out_of_range_writes_nothing_of_the_frame(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    path = tmp_path / "out.mcap"
    with OutputWriter(path, metadata={}) as writer:
        with pytest.raises(LogWriteError, match=r"does not fit builtin_interfaces/Time"):
            writer.write_frame(make_frame(rng, stamp_ns=2**31 * 10**9))
        bad = make_frame(rng, methods=("ekf",))
        table = bad.methods[0].updated
        table.first_stamp_ns[0] = -1
        with pytest.raises(LogWriteError, match=r"first_stamp -1 ns"):
            writer.write_frame(bad)
    assert read_all(path) == {}


def test_empty_frame_and_empty_tables(tmp_path: Path, rng: np.random.Generator) -> None:
    frame = make_frame(rng, methods=("ekf",), n_map=0, n_updated=0)
    no_tracks = TrackOverlay(
        ids=np.zeros(0, dtype=np.uint64),
        raw_px=np.zeros((0, 2), dtype=np.float32),
        tails_px=np.zeros((0, 5, 2), dtype=np.float32),
        is_new=np.zeros(0, dtype=bool),
    )
    frame = FrameOutput(
        frame.stamp_ns,
        frame.world_frame,
        frame.camera_frame,
        frame.image_topic,
        frame.pose,
        no_tracks,
        frame.methods,
    )
    path = tmp_path / "out.mcap"
    with OutputWriter(path, metadata={}) as writer:
        writer.write_frame(frame)
        assert writer.nonfinite_dropped == {}  # NaN means without updates are expected
    topics = read_all(path)
    assert topics["/ratkf/ekf/map"][0][3].landmarks == []
    # nothing retired: no retired landmarks, no cloud; the ellipsoids of the last image
    # are still cleared
    assert "/ratkf/ekf/retired" not in topics and "/ratkf/ekf/cloud" not in topics
    assert len(topics["/ratkf/ekf/ellipsoids"][0][3].markers) == 1
    assert [a.points for a in topics["/ratkf/tracks"][0][3].points] == [[], [], []]
    diag = topics["/ratkf/ekf/diagnostics"][0][3]
    assert diag.updates == []


def _converged(table: LandmarkTable, frame: FrameOutput) -> LandmarkTable:
    """The rows of ``table`` drawn as ellipsoids at ``frame``: largest sigma at most 10 % of
    the distance from the camera (computed here with numpy's eigvalsh)."""
    sigma = np.sqrt(np.clip(np.linalg.eigvalsh(table.covariances)[:, 2], 0.0, None))
    distance = np.linalg.norm(table.positions_xyz - frame.pose.center_w, axis=1)
    rows = np.flatnonzero(sigma <= 0.1 * distance)
    return LandmarkTable(*(getattr(table, f)[rows] for f in LandmarkTable.__slots__))


def test_ellipsoids_only_for_converged_landmarks(tmp_path: Path, rng: np.random.Generator) -> None:
    table = random_table(rng, 3)
    table.covariances[:] = np.diag([0.0001, 0.0001, 0.01])  # sigma max 0.1 m
    table.positions_xyz[:] = [[0.0, 0.0, 4.5], [0.0, 0.0, 5.5], [0.0, 0.0, 30.0]]
    frame = make_frame(rng, methods=("ekf",), n_updated=0)
    frame.pose.center_w[:] = 0.0
    result = frame.methods[0]
    frame.methods[0] = MethodFrame(
        "ekf", result.updated, result.batch, result.counts, None, ellipsoids=table
    )
    path = tmp_path / "out.mcap"
    with OutputWriter(path, metadata={}) as writer:
        writer.write_frame(frame)
    first, *spheres = read_all(path)["/ratkf/ekf/ellipsoids"][0][3].markers
    assert first.action == 3  # DELETEALL: the previous image's ellipsoids go
    # 0.1 m at 4.5 m is 2.2 % of the distance: not converged (2 %); at 5.5 m and 30 m it is
    assert [m.id for m in spheres] == table.ids[1:].astype(int).tolist()
