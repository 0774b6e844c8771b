from __future__ import annotations

import cv2
import numpy as np
import pytest

from ratkf_cli.errors import ConfigError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.tracking import FeatureTracker, TrackerParams

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def _texture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    blur = cv2.GaussianBlur(rng.uniform(0, 255, (480, 640)), (0, 0), 3)
    return ((blur - 127) * 8 + 127).clip(0, 255).astype(np.uint8)


def test_tracks_a_known_shift_and_keeps_ids() -> None:
    cam = CameraModel(640, 480, K, np.zeros(5))
    tracker = FeatureTracker(cam, TrackerParams(max_features=200))
    img = _texture()
    first = tracker.track(img)
    assert len(first) == 200 and first.is_new.all()
    shifted = cv2.warpAffine(img, np.float32([[1, 0, 2.5], [0, 1, -1.25]]), (640, 480))
    second = tracker.track(shifted)
    old = ~second.is_new
    assert old.sum() > 150
    before = first.raw_px[np.searchsorted(first.ids, second.ids[old])]
    shift = second.raw_px[old] - before
    np.testing.assert_allclose(shift, np.broadcast_to([2.5, -1.25], shift.shape), atol=0.1)
    np.testing.assert_allclose(second.tails_px[old][:, -2], before)
    # new tracks get fresh ids
    assert second.ids[second.is_new].min(initial=10**9) > first.ids.max()


def test_forward_backward_check_drops_tracks_on_an_unrelated_image() -> None:
    cam = CameraModel(640, 480, K, np.zeros(5))
    tracker = FeatureTracker(cam, TrackerParams(max_features=100))
    first = tracker.track(_texture(0))
    second = tracker.track(_texture(1))
    assert len(second.lost_ids) > 0.8 * len(first)


def test_grid_spreads_features_over_the_image() -> None:
    cam = CameraModel(640, 480, K, np.zeros(5))
    frame = FeatureTracker(cam, TrackerParams(max_features=96)).track(_texture())
    cols = np.clip((frame.raw_px[:, 0] * 8 / 640).astype(int), 0, 7)
    rows = np.clip((frame.raw_px[:, 1] * 6 / 480).astype(int), 0, 5)
    assert len(set(zip(cols.tolist(), rows.tolist(), strict=True))) >= 40


def test_undistorted_pixels_use_the_camera_model() -> None:
    D = np.array([-0.25, 0.08, 0.001, -0.0005, 0.0])
    cam = CameraModel(640, 480, K, D)
    frame = FeatureTracker(cam).track(_texture())
    np.testing.assert_allclose(
        frame.undistorted_px, cam.undistort_pixels(frame.raw_px.astype(float)), atol=1e-9
    )


def test_bad_parameters_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="max-features"):
        TrackerParams(max_features=0)


def test_misfit_is_high_where_the_patch_straddles_two_motions() -> None:
    """TrackFrame.misfit: the KLT patch error over the image's 90th percentile; a corner on
    the line where two halves of the image move differently (a depth edge) fits worst."""
    cam = CameraModel(640, 480, K, np.zeros(5))
    tracker = FeatureTracker(cam, TrackerParams(max_features=300))
    img = _texture(2)
    first = tracker.track(img)
    assert first.misfit is not None and np.isnan(first.misfit).all()  # no match yet
    left = cv2.warpAffine(img, np.float32([[1, 0, 1.3], [0, 1, 0.4]]), (640, 480))
    right = cv2.warpAffine(img, np.float32([[1, 0, 3.3], [0, 1, 0.4]]), (640, 480))
    moved = np.hstack([left[:, :320], right[:, 320:]]).astype(np.float64)
    noise = np.random.default_rng(5).normal(0.0, 2.0, moved.shape)
    moved = (moved + noise).clip(0, 255).astype(np.uint8)  # halves moved by 1.3 and 3.3 px
    second = tracker.track(moved)
    assert second.misfit is not None and second.misfit.shape == second.ids.shape
    old = ~second.is_new
    assert np.isnan(second.misfit[second.is_new]).all()
    m = second.misfit[old]
    assert np.isfinite(m).all()
    assert 0.05 < np.mean(m > 1.0) < 0.15  # the worst tenth, by definition
    near = np.abs(second.raw_px[old, 0] - 321.0) < 8.0
    assert near.sum() >= 3
    assert np.median(m[near]) > 1.0 > np.median(m[~near])
