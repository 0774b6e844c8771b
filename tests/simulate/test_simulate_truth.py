"""Truth consistency: geometry, projection, rendering and odometry noise agree with each other."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation
from simulate_helpers import SimLog

from ratkf_cli.simulate import (
    CorridorScenario,
    Renderer,
    SceneTruth,
    TruthError,
    default_truth_path,
)
from ratkf_cli.simulate.scene import Rectangle, SceneGeometry, corridor_geometry


def _decoded_images(log: SimLog) -> list[tuple[int, np.ndarray]]:
    out = []
    with AnyReader([log.path]) as reader:
        conns = [c for c in reader.connections if c.topic == "/camera/image_raw/compressed"]
        for c, t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, c.msgtype)
            img = cv2.imdecode(msg.data, cv2.IMREAD_GRAYSCALE)
            assert img is not None
            out.append((t, img))
    return out


def _scene_samples(truth: SceneTruth, per_rect: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = []
    for r in truth.geometry.rectangles:
        ab = rng.random((per_rect, 2))
        pts.append(r.origin + ab[:, :1] * r.edge_u + ab[:, 1:] * r.edge_v)
    return np.concatenate(pts)


def test_default_truth_path() -> None:
    assert default_truth_path("logs/run.mcap") == Path("logs/run.mcap.truth.json")
    assert default_truth_path(Path("logs/bag/")) == Path("logs/bag.truth.json")


def test_truth_document_layout(short_log: SimLog) -> None:
    doc = json.loads(short_log.summary.truth_path.read_text())
    assert doc["schema"] == "ratkf-simulate-truth" and doc["schema_version"] == 1
    assert doc["world_frame"] == "odom" and doc["camera_frame"] == "camera_optical_frame"
    assert doc["camera"]["model"] == "plumb_bob"
    assert len(doc["camera_poses"]) == 20 and len(doc["base_poses"]) == 100
    pose = doc["camera_poses"][0]
    assert set(pose) == {"stamp_ns", "position", "quat_xyzw"}
    assert isinstance(pose["stamp_ns"], int)
    assert len(doc["scene"]["rectangles"]) == len(corridor_geometry().rectangles)
    assert np.array(doc["scene"]["rectangles"][0]["corners"]).shape == (4, 3)


def test_projected_scene_points_come_back_through_true_points(short_log: SimLog) -> None:
    truth = short_log.truth
    pts = _scene_samples(truth, 300, seed=1)
    checked = 0
    for stamp in truth.image_stamps_ns[[0, 9, 19]]:
        uv, depth = truth.project(int(stamp), pts)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= 639) & (uv[:, 1] >= 0) & (uv[:, 1] <= 479)
        keep = inside & truth.visible(int(stamp), pts)
        assert keep.sum() > 300
        stamps = np.full(keep.sum(), stamp, dtype=np.int64)
        back = truth.true_points(stamps, uv[keep])
        assert np.abs(back - pts[keep]).max() < 1e-6
        np.testing.assert_allclose(truth.true_depths(stamps, uv[keep]), depth[keep], atol=1e-6)
        checked += int(keep.sum())
    assert checked > 1000


def test_scene_depths_mostly_between_1_5_and_6_m(short_log: SimLog) -> None:
    truth = short_log.truth
    u, v = np.meshgrid(np.arange(8, 640, 16.0), np.arange(8, 480, 16.0))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    depths = np.concatenate(
        [truth.true_depths(np.full(len(uv), s), uv) for s in truth.image_stamps_ns[::5]]
    )
    assert np.isfinite(depths).all()
    assert depths.min() > 0.5
    assert np.mean((depths > 1.5) & (depths < 6.0)) > 0.6


def test_rendered_texture_has_corners_and_moves(short_log: SimLog) -> None:
    images = _decoded_images(short_log)
    counts = [len(cv2.goodFeaturesToTrack(img, 400, 0.01, 8)) for _, img in images[::5]]
    assert min(counts) > 200
    diff = np.abs(images[0][1].astype(int) - images[1][1].astype(int)).mean()
    assert diff > 10  # the camera moved: the image changed well beyond the sensor noise


def test_klt_tracks_follow_the_reprojected_geometry(short_log: SimLog) -> None:
    truth = short_log.truth
    images = _decoded_images(short_log)
    errors = []
    for k in (0, 8, 15):
        (s0, img0), (s1, img1) = images[k], images[k + 1]
        corners = cv2.goodFeaturesToTrack(img0, 300, 0.01, 10)
        assert corners is not None
        uv0 = corners.reshape(-1, 2).astype(np.float64)
        world = truth.true_points(np.full(len(uv0), s0), uv0)
        uv1, _ = truth.project(s1, world)
        tracked, status, _ = cv2.calcOpticalFlowPyrLK(
            img0, img1, corners.astype(np.float32), None, winSize=(21, 21), maxLevel=3
        )
        back, status_b, _ = cv2.calcOpticalFlowPyrLK(
            img1, img0, tracked, None, winSize=(21, 21), maxLevel=3
        )
        fb = np.linalg.norm(back.reshape(-1, 2) - uv0, axis=1)
        ok = (
            (status.ravel() == 1)
            & (status_b.ravel() == 1)
            & (fb < 0.5)
            & truth.visible(s1, world)
            & (uv1[:, 0] > 12)
            & (uv1[:, 0] < 627)
            & (uv1[:, 1] > 12)
            & (uv1[:, 1] < 467)
        )
        assert ok.sum() > 150
        errors.append(np.linalg.norm(tracked.reshape(-1, 2)[ok] - uv1[ok], axis=1))
    err = np.concatenate(errors)
    assert np.median(err) < 0.5
    assert np.mean(err < 1.0) > 0.95


def test_odometry_noise_matches_the_documented_sigma(long_log: SimLog) -> None:
    truth = long_log.truth
    with AnyReader([long_log.path]) as reader:
        conns = [c for c in reader.connections if c.topic == "/odom"]
        odoms = [
            (t, reader.deserialize(raw, c.msgtype))
            for c, t, raw in reader.messages(connections=conns)
        ]
    assert len(odoms) == 700
    stamps = np.array([t for t, _ in odoms])
    np.testing.assert_array_equal(stamps, truth.base_stamps_ns)
    pos = np.array(
        [[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for _, m in odoms]
    )
    quat = np.array(
        [
            [
                m.pose.pose.orientation.x,
                m.pose.pose.orientation.y,
                m.pose.pose.orientation.z,
                m.pose.pose.orientation.w,
            ]
            for _, m in odoms
        ]
    )
    dp = pos - truth.base_positions
    dtheta = (Rotation.from_quat(quat) * Rotation.from_quat(truth.base_quat_xyzw).inv()).as_rotvec()
    cov = odoms[0][1].pose.covariance.reshape(6, 6)
    sigma = np.sqrt(np.diag(cov))
    np.testing.assert_allclose(sigma, [0.005] * 3 + [math.radians(0.1)] * 3, rtol=1e-12)
    err = np.hstack([dp, dtheta])
    std = err.std(axis=0, ddof=1)
    np.testing.assert_allclose(std, sigma, rtol=0.15)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * sigma / math.sqrt(len(err)))
    # Independent per message: no lag-1 correlation to speak of.
    lag1 = [np.corrcoef(err[:-1, i], err[1:, i])[0, 1] for i in range(6)]
    assert max(abs(c) for c in lag1) < 0.15


def test_intersect_hits_and_misses() -> None:
    geo = corridor_geometry(boxes=False)
    origins = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 5.0]])
    dirs = np.array([[0.0, 0.0, -2.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    points, depth, index = geo.intersect(origins, dirs)
    names = [geo.rectangles[i].name if i >= 0 else None for i in index]
    assert names == ["floor", "wall_left", "wall_end", None]
    np.testing.assert_allclose(points[:3], [[0, 0, 0], [0, 1.5, 1.0], [10.0, 0, 1.0]])
    np.testing.assert_allclose(depth[:3], [1.0, 1.5, 10.0])
    assert np.isinf(depth[3]) and np.isnan(points[3]).all()


def test_rectangle_validation() -> None:
    with pytest.raises(Exception, match="not a rectangle"):
        Rectangle("bad", np.array([[0, 0, 0], [1, 0, 0], [1, 2, 0], [0.5, 1, 0]], float))
    with pytest.raises(Exception, match="not unique"):
        r = Rectangle("a", np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float))
        SceneGeometry((r, r))


def test_truth_errors(short_log: SimLog, tmp_path: Path) -> None:
    truth = short_log.truth
    with pytest.raises(TruthError, match="not an image stamp"):
        truth.true_points(np.array([truth.image_stamps_ns[0] + 1]), np.array([[320.0, 240.0]]))
    with pytest.raises(TruthError, match="not found"):
        SceneTruth.load(tmp_path / "missing.truth.json")
    bad = tmp_path / "bad.truth.json"
    bad.write_text("{not json")
    with pytest.raises(TruthError, match="invalid JSON"):
        SceneTruth.load(bad)
    bad.write_text(json.dumps({"schema": "other"}))
    with pytest.raises(TruthError, match="not a ratkf truth file"):
        SceneTruth.load(bad)
    doc = dict(truth.document)
    del doc["camera"]
    bad.write_text(json.dumps(doc))
    with pytest.raises(TruthError, match="malformed"):
        SceneTruth.load(bad)


def test_render_time_per_frame() -> None:
    sc = CorridorScenario(seconds=1.0)
    renderer = Renderer(sc.textured_scene(), sc.camera_model(), sc.render_settings())
    poses = sc.camera_poses(sc.image_stamps_ns())
    R = poses.rotation.as_matrix()
    renderer.render(R[0], poses.translation[0], 0)  # warm-up
    t0 = time.perf_counter()
    for k in range(1, 6):
        renderer.render(R[k], poses.translation[k], k)
    per_frame = (time.perf_counter() - t0) / 5
    # The target is < 60 ms on a developer machine; allow slack for loaded CI runners.
    assert per_frame < 0.25
