"""The ground-truth-pose triangulation used to score filters on real images."""

from __future__ import annotations

import numpy as np

from ratkf_cli.evaluation.triangulation import SightingLog, triangulate

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def _log(points: np.ndarray, centres: np.ndarray) -> SightingLog:
    """Cameras looking along +z from ``centres`` ``(C, 3)``; every point seen by each."""
    log = SightingLog()
    for c in centres:
        log.poses.append((np.eye(3), c))
    for track, X in enumerate(points):
        for index, c in enumerate(centres):
            uvw = K @ (X - c)
            if uvw[2] > 0:
                log.sightings[track].append((index, uvw[:2] / uvw[2]))
    return log


def test_noise_free_sightings_give_the_points_back() -> None:
    points = np.array([[0.3, -0.2, 4.0], [-1.0, 0.5, 7.0], [0.0, 0.0, 2.5]])
    centres = np.c_[np.linspace(0, 0.6, 6), np.zeros(6), np.zeros(6)]
    tri = triangulate(_log(points, centres), K)
    assert tri.ids.tolist() == [0, 1, 2]
    np.testing.assert_allclose(tri.points_w, points, atol=1e-9)
    np.testing.assert_allclose(tri.depth_m, points[:, 2], atol=1e-9)
    assert (tri.rms_px < 1e-6).all()
    assert (tri.views == 6).all()
    assert tri.parallax_deg[2] > tri.parallax_deg[1]  # nearer, wider angle


def test_tracks_without_parallax_or_views_are_left_out() -> None:
    points = np.array([[0.3, -0.2, 4.0], [0.0, 0.0, 4000.0]])
    centres = np.c_[np.linspace(0, 0.6, 6), np.zeros(6), np.zeros(6)]
    log = _log(points, centres)
    log.sightings[2] = log.sightings[0][:1]  # one view: a ray only
    tri = triangulate(log, K)
    assert tri.ids.tolist() == [0]  # track 1: 0.009 deg of parallax; track 2: one view
    # without the parallax line the solver's own verdict (depth not determined) holds
    assert triangulate(log, K, min_parallax_deg=0.0, min_views=1).ids.tolist() == [0]
