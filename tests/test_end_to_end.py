"""The whole chain on the bundled corridor: read, track, estimate, write, score.

Scored against the simulator's scene truth: each landmark's true point is the ray cast
from its first raw pixel through the true camera at its first stamp.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from ratkf_cli.cli import main
from ratkf_cli.simulate.truth import SceneTruth, default_truth_path

EXPECTED_TYPES = {
    "/ratkf/ekf/landmarks": "ratkf_msgs/msg/LandmarkArray",
    "/ratkf/ekf/map": "ratkf_msgs/msg/LandmarkArray",
    "/ratkf/ekf/retired": "ratkf_msgs/msg/LandmarkArray",
    "/ratkf/ekf/diagnostics": "ratkf_msgs/msg/FrameDiagnostics",
    "/ratkf/ekf/cloud": "sensor_msgs/msg/PointCloud2",
    "/ratkf/ekf/map_cloud": "sensor_msgs/msg/PointCloud2",
    "/ratkf/ekf/ellipsoids": "visualization_msgs/msg/MarkerArray",
    "/ratkf/rational/landmarks": "ratkf_msgs/msg/LandmarkArray",
    "/ratkf/rational/map": "ratkf_msgs/msg/LandmarkArray",
    "/ratkf/rational/retired": "ratkf_msgs/msg/LandmarkArray",
    "/ratkf/rational/diagnostics": "ratkf_msgs/msg/FrameDiagnostics",
    "/ratkf/rational/cloud": "sensor_msgs/msg/PointCloud2",
    "/ratkf/rational/map_cloud": "sensor_msgs/msg/PointCloud2",
    "/ratkf/rational/ellipsoids": "visualization_msgs/msg/MarkerArray",
    "/ratkf/tracks": "foxglove_msgs/msg/ImageAnnotations",
    "/ratkf/camera_pose": "geometry_msgs/msg/PoseStamped",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    # copied input topics
    "/camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/odom": "nav_msgs/msg/Odometry",
    "/tf_static": "tf2_msgs/msg/TFMessage",
}


@pytest.fixture(scope="module")
def corridor_run(corridor_ekf_rational: Path) -> Path:
    return corridor_ekf_rational


def _decoded(path: Path) -> dict[str, list[object]]:
    topics: dict[str, list[object]] = {}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            topics.setdefault(channel.topic, []).append(decoded)
    return topics


@pytest.fixture(scope="module")
def corridor_topics(corridor_run: Path) -> dict[str, list[object]]:
    """Every message of :func:`corridor_run`, decoded once for the tests that read them."""
    return _decoded(corridor_run)


def test_every_topic_decodes_independently_with_contract_schema_names(
    corridor_run: Path, corridor_topics: dict[str, list[object]]
) -> None:
    with corridor_run.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    found = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert found == EXPECTED_TYPES
    topics = corridor_topics
    assert set(topics) == set(EXPECTED_TYPES)
    assert len(topics["/ratkf/camera_pose"]) == 100
    assert all(len(v) > 0 for v in topics.values())
    with AnyReader([corridor_run]) as reader:
        assert {c.topic for c in reader.connections} == set(EXPECTED_TYPES)


def test_metadata_records_the_configuration(corridor_run: Path, sample_log: Path) -> None:
    with corridor_run.open("rb") as f:
        records = list(make_reader(f).iter_metadata())
    meta = {r.name: r.metadata for r in records}
    assert '"init_depth_m": 10.0' in meta["ratkf"]["config"]
    assert meta["ratkf"]["ratkf_version"]
    # the input's own metadata record is copied after the run's
    with sample_log.open("rb") as f:
        (simulated,) = list(make_reader(f).iter_metadata())
    assert [r.name for r in records] == ["ratkf", "ratkf.simulate"]
    assert records[1].metadata == simulated.metadata


def _final_map(topics: dict[str, list[object]], method: str) -> dict[str, np.ndarray]:
    arr = topics[f"/ratkf/{method}/map"][-1]
    L = arr.landmarks  # type: ignore[attr-defined]
    return {
        "pos": np.array([[lm.position.x, lm.position.y, lm.position.z] for lm in L]),
        "status": np.array([lm.status for lm in L]),
        "sightings": np.array([lm.sightings for lm in L]),
        "first_ns": np.array(
            [lm.first_stamp.sec * 10**9 + lm.first_stamp.nanosec for lm in L], dtype=np.int64
        ),
        "first_uv": np.array([[lm.first_u, lm.first_v] for lm in L], dtype=np.float64),
    }


def test_map_cloud_grows_at_doubling_images_and_ends_with_the_final_map(
    corridor_topics: dict[str, list[object]],
) -> None:
    """What a viewer shows after a seek: every landmark so far at images 1, 2, 4, ... 64
    and at the last (100th) one."""
    topics = corridor_topics
    stamps = [
        c.header.stamp.sec * 10**9 + c.header.stamp.nanosec  # type: ignore[attr-defined]
        for c in topics["/ratkf/camera_pose"]
    ]
    for method in ("ekf", "rational"):
        clouds = topics[f"/ratkf/{method}/map_cloud"]
        got = [c.header.stamp.sec * 10**9 + c.header.stamp.nanosec for c in clouds]  # type: ignore[attr-defined]
        assert got == [stamps[i - 1] for i in (1, 2, 4, 8, 16, 32, 64, 100)]
        ids = [
            np.frombuffer(bytes(c.data), dtype=np.uint8)
            .reshape(-1, 28)[:, 12:16]  # type: ignore[attr-defined]
            .copy()
            .view(np.uint32)
            .ravel()
            for c in clouds
        ]
        assert all(len(np.unique(i)) == len(i) for i in ids)  # every landmark once
        assert all(set(a) <= set(b) for a, b in zip(ids, ids[1:], strict=False))  # growing
        final = topics[f"/ratkf/{method}/map"][-1].landmarks  # type: ignore[attr-defined]
        finite = [lm.id for lm in final if np.isfinite(lm.position.x)]
        assert sorted(ids[-1].tolist()) == sorted(int(i) & 0xFFFFFFFF for i in finite)
        # about twice the final map, plus the first image's tracks (300) per doubling
        assert sum(len(i) for i in ids) <= 2 * len(ids[-1]) + 300 * len(ids)


def _camera_poses(topics: dict[str, list[object]]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    from scipy.spatial.transform import Rotation

    poses = {}
    for msg in topics["/ratkf/camera_pose"]:
        p, o = msg.pose.position, msg.pose.orientation  # type: ignore[attr-defined]
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec  # type: ignore[attr-defined]
        poses[stamp] = (
            np.array([p.x, p.y, p.z]),
            Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix(),
        )
    return poses


def test_rational_never_diverges_ekf_does_and_rational_is_accurate(
    corridor_topics: dict[str, list[object]], sample_log: Path
) -> None:
    topics = corridor_topics
    truth = SceneTruth.load(default_truth_path(sample_log))
    poses = _camera_poses(topics)
    figures = {}
    for method in ("ekf", "rational"):
        m = _final_map(topics, method)
        # depth of each landmark in the camera that first saw it
        first_depth = np.array(
            [
                (poses[int(t)][1].T @ (x - poses[int(t)][0]))[2]
                for t, x in zip(m["first_ns"], m["pos"], strict=True)
            ]
        )
        behind_first = int((first_depth <= 0).sum())
        diverged = int((m["status"] == 2).sum())
        seen = m["sightings"] >= 6
        true_pts = truth.true_points(m["first_ns"][seen], m["first_uv"][seen])
        true_depth = truth.true_depths(m["first_ns"][seen], m["first_uv"][seen])
        rel = np.linalg.norm(m["pos"][seen] - true_pts, axis=1) / true_depth
        figures[method] = (len(m["pos"]), diverged, behind_first, float(np.median(rel)))
    n, diverged, behind, median = figures["rational"]
    assert n > 500
    assert diverged == 0 and behind == 0, figures
    assert median <= 0.05, figures
    n_ekf, diverged_ekf, behind_ekf, _ = figures["ekf"]
    assert diverged_ekf >= max(20, 0.05 * n_ekf), figures
    assert behind_ekf > 0


def test_summary_table_lists_both_methods(short_sample_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "o.mcap"
    result = CliRunner().invoke(
        main,
        [
            "run",
            str(short_sample_log),
            "-o",
            str(out),
            "--method",
            "ekf",
            "--method",
            "rational",
            "--no-copy-input",
            "--max-features",
            "80",
        ],
    )
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    header = next(line for line in lines if line.startswith("method"))
    assert header.split() == [
        "method",
        "landmarks",
        "updates",
        "corrected",
        "rejected",
        "diverged",
        "mean",
        "r",
        "health",
    ]
    assert any(line.startswith("ekf ") for line in lines)
    assert any(line.startswith("rational ") for line in lines)
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert "/odom" not in {c.topic for c in summary.channels.values()}


def test_json_summary(short_sample_log: Path, tmp_path: Path) -> None:
    import json

    result = CliRunner().invoke(
        main,
        [
            "run",
            str(short_sample_log),
            "-o",
            str(tmp_path / "o.mcap"),
            "--json",
            "--no-copy-input",
            "--max-features",
            "60",
        ],
    )
    assert result.exit_code == 0
    data = json.loads(result.output)
    assert data["images_processed"] == 30
    assert data["methods"][0]["method"] == "rational"
    assert data["topics"]["pose_topic"] == "/odom"
