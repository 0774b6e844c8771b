"""Descriptor tracks: the epipolar gate, large motion, re-observation after a gap, auto."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from ratkf_cli.cli import main
from ratkf_cli.errors import ConfigError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.tracking import (
    DescriptorTracker,
    FeatureTracker,
    TrackerParams,
    choose_tracker,
    make_tracker,
)
from ratkf_cli.tracking.epipolar import epipolar_gate, in_front, relative_covariance

F_PX, W, H = 300.0, 320, 240
K = np.array([[F_PX, 0, W / 2], [0, F_PX, H / 2], [0, 0, 1.0]])
CAMERA = CameraModel(W, H, K, np.zeros(5))
ZERO = np.zeros(50, dtype=np.intp)  # every track seen from the first pose


def _pose(center: np.ndarray, rotvec: np.ndarray | None = None, cov: np.ndarray | None = None):
    rot = Rotation.from_rotvec(np.zeros(3) if rotvec is None else rotvec).as_matrix()
    c = np.asarray(center, dtype=np.float64)
    return CameraPose(0, rot, c, cov, c.copy())


def _project(pose: CameraPose, X: np.ndarray) -> np.ndarray:
    Xc = (X - pose.center_w) @ pose.rotation_wc
    uv = Xc @ K.T
    return uv[:, :2] / uv[:, 2:3]


@pytest.fixture()
def scene() -> tuple[CameraPose, CameraPose, np.ndarray]:
    rng = np.random.default_rng(1)
    X = np.c_[rng.uniform(-1, 1, 50), rng.uniform(-0.7, 0.7, 50), rng.uniform(2, 6, 50)]
    a = _pose(np.zeros(3))
    b = _pose(np.array([0.3, 0.05, 0.1]), np.array([0.02, -0.05, 0.01]))
    return a, b, X


def test_gate_allows_true_pairs_and_rejects_points_off_the_line(scene) -> None:
    a, b, X = scene
    xa, xb = _project(a, X), _project(b, X)
    sig = np.full(len(X), 1.0)
    allowed = epipolar_gate([a], ZERO, b, K, xa, xb, sig, sig, 9.0)
    assert allowed.shape == (50, 50)
    assert np.diagonal(allowed).all()
    # 10 px perpendicular to the translation's image direction: off every line
    off = xb + np.array([0.0, 10.0])
    assert not np.diagonal(epipolar_gate([a], ZERO, b, K, xa, off, sig, sig, 9.0)).any()
    assert in_front([a], ZERO, b, K, xa, xb).all()


def test_a_pair_behind_a_camera_is_no_match() -> None:
    a = _pose(np.zeros(3))
    b = _pose(np.array([0.0, 0.0, 4.0]))  # b stands 4 m ahead, looking the same way
    X = np.array([[0.3, 0.2, 2.0]])  # in front of a, behind b: its image in b is mirrored
    xa = _project(a, X)
    Xc = X - b.center_w
    xb = (Xc @ K.T)[:, :2] / (Xc @ K.T)[:, 2:3]
    assert epipolar_gate([a], ZERO[:1], b, K, xa, xb, np.ones(1), np.ones(1), 9.0)[0, 0]
    assert not in_front([a], ZERO[:1], b, K, xa, xb)[0]


def test_pose_covariance_widens_the_gate(scene) -> None:
    a, b, X = scene
    xa, xb = _project(a, X), _project(b, X) + np.array([0.0, 8.0])
    sig = np.full(len(X), 1.0)
    assert not np.diagonal(epipolar_gate([a], ZERO, b, K, xa, xb, sig, sig, 9.0)).any()
    rot = np.radians(1.0) ** 2  # 1 degree: about 5 px at 300 px focal length
    cov = np.diag([1e-4] * 3 + [rot] * 3)
    b_cov = CameraPose(0, b.rotation_wc, b.center_w, cov, b.pivot_w)
    assert np.diagonal(epipolar_gate([a], ZERO, b_cov, K, xa, xb, sig, sig, 9.0)).mean() > 0.8


def test_relative_covariance_is_the_growth_or_the_sum() -> None:
    small, big = np.eye(6) * 1e-4, np.eye(6) * 3e-4
    a, b = _pose(np.zeros(3), cov=small), _pose(np.ones(3), cov=big)
    assert np.allclose(relative_covariance(a, b), 2e-4 * np.eye(6))  # odometry drift
    assert np.allclose(relative_covariance(a, a), 2e-4 * np.eye(6))  # independent errors
    assert relative_covariance(_pose(np.zeros(3)), _pose(np.ones(3))) is None


def test_without_baseline_the_rotated_point_is_gated(scene) -> None:
    a, _, X = scene
    b = _pose(np.zeros(3), np.array([0.0, 0.1, 0.0]))  # pure rotation
    xa, xb = _project(a, X), _project(b, X)
    sig = np.full(len(X), 1.0)
    assert np.diagonal(epipolar_gate([a], ZERO, b, K, xa, xb, sig, sig, 9.0)).all()
    assert not np.diagonal(epipolar_gate([a], ZERO, b, K, xa, xb + 6.0, sig, sig, 9.0)).any()


def _texture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 255, (H + 40, 4 * W), dtype=np.uint8)
    return cv2.GaussianBlur(cv2.resize(noise, None, fx=1, fy=1), (5, 5), 1.5)


def _frames(shift_px: int, n: int) -> list[tuple[np.ndarray, CameraPose]]:
    """A fronto-parallel plane 3 m ahead; the camera moves right ``shift_px`` per image."""
    tex = _texture()
    depth = 3.0
    out = []
    for k in range(n):
        x0 = 20 + shift_px * k
        gray = np.ascontiguousarray(tex[20 : 20 + H, x0 : x0 + W])
        out.append((gray, _pose(np.array([x0 * depth / F_PX, 0.0, 0.0]))))
    return out


def _lengths(tracker, frames) -> float:
    seen: dict[int, int] = {}
    for gray, pose in frames:
        for i in tracker.track(gray, pose).ids:
            seen[int(i)] = seen.get(int(i), 0) + 1
    return float(np.mean(list(seen.values())))


def test_descriptor_tracks_survive_motion_that_klt_loses() -> None:
    frames = _frames(shift_px=45, n=6)  # 45 px per image, far beyond KLT's window
    klt = _lengths(FeatureTracker(CAMERA, TrackerParams(kind="klt", pyramid_levels=0)), frames)
    orb = _lengths(DescriptorTracker(CAMERA, TrackerParams(kind="orb")), frames)
    assert orb > 2.0 > klt


@pytest.mark.parametrize("kind", ["orb", "sift"])
def test_a_landmark_seen_again_after_a_gap_keeps_its_track(kind: str) -> None:
    frames = _frames(shift_px=8, n=7)
    params = TrackerParams(kind=kind, max_gap_images=3)
    tracker = DescriptorTracker(CAMERA, params)
    before = tracker.track(*frames[0])
    tracker.track(*frames[1])
    for gray, pose in frames[2:4]:  # two images of a covered lens: nothing is seen
        blank = tracker.track(np.zeros_like(gray), pose)
        assert len(blank) == 0 and len(blank.lost_ids) == 0
    again = tracker.track(*frames[4])
    returned = np.intersect1d(before.ids, again.ids[~again.is_new])
    assert returned.size > 0.5 * len(before)
    # with no gap allowed the same tracks are lost and new ones start
    tracker = DescriptorTracker(CAMERA, TrackerParams(kind=kind, max_gap_images=0))
    tracker.track(*frames[0])
    tracker.track(*frames[1])
    lost = tracker.track(np.zeros_like(frames[2][0]), frames[2][1]).lost_ids
    assert lost.size > 0
    assert np.intersect1d(lost, tracker.track(*frames[3]).ids).size == 0


def test_track_frames_keep_the_contract() -> None:
    tracker = make_tracker(CAMERA, TrackerParams(kind="orb", max_features=80))
    prev_max = -1
    for gray, pose in _frames(shift_px=10, n=4):
        f = tracker.track(gray, pose)
        assert len(f) <= 80 and len(np.unique(f.ids)) == len(f)
        assert np.all(np.diff(f.ids.astype(np.int64)) > 0)  # increasing with creation
        assert f.ids[f.is_new].min(initial=np.iinfo(np.int64).max) > prev_max
        prev_max = max(prev_max, int(f.ids.max()))
        assert f.tails_px.shape == (len(f), 10, 2)
        assert np.allclose(f.tails_px[:, -1], f.raw_px)
        assert np.allclose(f.undistorted_px, f.raw_px, atol=1e-3)


def test_auto_chooses_by_the_frame_rate() -> None:
    assert choose_tracker("klt", 1.0) == ("klt", "")
    assert choose_tracker("auto", 0.1)[0] == "klt"
    kind, reason = choose_tracker("auto", 1.0)
    assert kind == "orb" and "1 Hz" in reason and "auto" in reason
    assert choose_tracker("auto", None)[0] == "klt"
    with pytest.raises(ConfigError, match="--tracker"):
        TrackerParams(kind="brisk")


def test_cli_rejects_an_unknown_tracker(sample_log: Path, tmp_path: Path) -> None:
    args = ["run", str(sample_log), "-o", str(tmp_path / "o.mcap"), "--tracker", "brisk"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code != 0 and "brisk" in result.output
    assert not (tmp_path / "o.mcap").exists()


def test_tracks_seen_from_different_poses_gate_as_one_call(scene) -> None:
    a, b, X = scene
    a2 = _pose(np.array([-0.2, 0.0, 0.0]), np.array([0.0, 0.03, 0.0]), np.eye(6) * 1e-5)
    b_cov = CameraPose(0, b.rotation_wc, b.center_w, np.eye(6) * 4e-5, b.pivot_w)
    which = np.arange(50) % 2
    xa = np.where((which == 0)[:, None], _project(a, X), _project(a2, X))
    xb = _project(b, X) + np.array([0.0, 3.0])
    sig = np.full(50, 1.0)
    both = epipolar_gate([a, a2], which, b_cov, K, xa, xb, sig, sig, 9.0)
    for g, pose in enumerate((a, a2)):
        rows = which == g
        alone = epipolar_gate(
            [pose], ZERO[: rows.sum()], b_cov, K, xa[rows], xb, sig[rows], sig, 9.0
        )
        assert np.array_equal(both[rows], alone)


def test_without_poses_tracks_match_by_descriptor_alone() -> None:
    tracker = DescriptorTracker(CAMERA, TrackerParams(kind="orb"))
    frames = _frames(shift_px=12, n=3)
    first = tracker.track(frames[0][0])
    second = tracker.track(frames[1][0])
    kept = np.intersect1d(first.ids, second.ids[~second.is_new])
    assert kept.size > 0.5 * len(first)
