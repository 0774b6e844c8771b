"""Depth edges: a landmark whose corner straddles two surfaces has no truth (``depth_edge``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ratkf_cli.evaluation.truth import REASONS, Sightings, scene_truth
from ratkf_cli.evaluation.truth.common import DEPTH_EDGE, OK, depth_edges, support_offsets
from ratkf_cli.evaluation.truth.depth import _depth_metres, _support
from ratkf_cli.simulate.messages import depth_image


def test_adjacent_jumps_make_an_edge_and_slopes_do_not() -> None:
    u = np.arange(7.0)
    plane = np.tile(2.0 * (1 + 0.004 * u), (7, 1))  # 0.4 %/px: ~62° incidence at f = 480 px
    step = np.where(np.arange(7) < 2, 1.24, 2.0) * np.ones((7, 1))  # 1129's edge, 2.5 px left
    holes = plane.copy()
    holes[3, 3] = np.nan  # an invalid depth pixel is no evidence
    void = plane.copy()
    void[0, 6] = np.inf  # a ray that hits nothing next to a surface
    small = np.where(np.arange(7) < 3, 2.0, 2.15) * np.ones((7, 1))  # 7.5 %
    got = depth_edges(np.stack([plane, step, holes, void, small, step.T]), 0.1)
    np.testing.assert_array_equal(got, [False, True, False, True, False, True])
    assert depth_edges(small[None], 0.05)[0]
    off = support_offsets(1)
    assert off.shape == (9, 2) and off[1].tolist() == [0.0, -1.0] and off[3].tolist() == [-1, 0]
    assert REASONS[DEPTH_EDGE] == "depth_edge"


def test_depth_image_support_reads_the_block_around_the_nearest_pixel() -> None:
    z = np.full((20, 30), 2.0, dtype=np.float32)
    z[:, 15:] = 3.0  # a vertical edge between columns 14 and 15
    z[5, 5] = 0.0  # 16UC1 no return
    m = _depth_metres(depth_image(1, "cam", z, "16UC1"), "test")
    uv = np.array([[12.6, 10.0], [11.4, 10.0], [5.0, 5.0], [1.0, 1.0]])
    s = _support(m, uv, 3)
    assert s.shape == (4, 7, 7)
    assert s[0, 3, 5] == 3.0 and s[1, 3, 6] == 2.0  # 13 + 2 = 15; 11 + 3 = 14
    assert np.isnan(s[2, 3, 3]) and np.isnan(s[3, 0, 0])  # the hole; off the image
    np.testing.assert_array_equal(depth_edges(s, 0.1), [True, False, False, False])


def test_scene_truth_gives_no_truth_next_to_a_depth_edge(sample_log: Path) -> None:
    """On the corridor's first image, row 240 has a depth jump (2.38 m to 3.63 m) between
    u = 608 and 609: pixels within 3 px of it get ``depth_edge``, the others their ray cast;
    ``edge_radius_px=0`` scores them all."""
    truth_path = sample_log.with_name(sample_log.name + ".truth.json")
    from ratkf_cli.simulate.truth import SceneTruth

    stamp = int(SceneTruth.load(truth_path).image_stamps_ns[0])
    u = np.array([606.5, 611.0, 604.0, 300.0, 20.0, 613.0])
    s = Sightings(
        np.arange(u.size, dtype=np.uint64),
        np.full(u.size, stamp, dtype=np.int64),
        np.column_stack([u, np.full(u.size, 240.0)]),
    )
    got = scene_truth(truth_path, s)
    np.testing.assert_array_equal(got.reason, [DEPTH_EDGE, DEPTH_EDGE, OK, OK, OK, OK])
    assert np.isnan(got.points_w[:2]).all() and np.isfinite(got.points_w[2:]).all()
    assert "depth edges" in got.detail
    every = scene_truth(truth_path, s, edge_radius_px=0)
    assert (every.reason == OK).all()
    np.testing.assert_array_equal(every.points_w[2:], got.points_w[2:])
