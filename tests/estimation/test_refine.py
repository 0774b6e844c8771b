"""``refined``: the offline optimum with outlier rejection (issue 25)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from estimation_helpers import K_VGA

from ratkf_cli.cli import main
from ratkf_cli.config import tracker_for_budget
from ratkf_cli.estimation import FilterParams, make_filter
from ratkf_cli.estimation.offline import (
    REASON_CONVERGED,
    REASON_SHORT_BASELINE,
    Cameras,
    Sightings,
    solve_landmarks,
)
from ratkf_cli.estimation.offline_kernels import solve5
from ratkf_cli.estimation.refine import (
    DECREMENT_TOLERANCE,
    MAX_RELATIVE_DEPTH_SIGMA,
    MAX_REPROJECTION_PX,
    REASON_LOW_ANGLE,
    REWEIGHT_PASSES,
    refine_landmarks,
    relative_depth_sigma,
    reprojection_px,
    triangulation_angle_deg,
)
from ratkf_cli.evaluation import read_run_output
from ratkf_cli.tracking.klt import TrackerParams


def _scene(m: int, n_cam: int, baseline: float, seed: int = 0):
    """Points 3-9 m ahead of cameras along x (identity rotation), exact sightings."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-2, 2, m), rng.uniform(-1, 1, m), rng.uniform(3, 9, m)])
    c = np.column_stack([np.linspace(0, baseline, n_cam), np.zeros(n_cam), np.zeros(n_cam)])
    cams = Cameras(KR=np.broadcast_to(K_VGA, (n_cam, 3, 3)).copy(), center_w=c, pose_cov=None,
                   pivot_w=c)  # fmt: skip
    lm = np.repeat(np.arange(m), n_cam)
    cam = np.tile(np.arange(n_cam), m)
    nd = np.einsum("sij,sj->si", cams.KR[cam], X[lm] - c[cam])
    z = nd[:, :2] / nd[:, 2:3] + 0.3 * rng.standard_normal((lm.size, 2))
    s = Sightings(landmark=lm, camera=cam, z_px=z, pixel_var=np.full(lm.size, 0.09))
    fb = np.tile([0.0, 0.0, 3.0], (m, 1))
    return X, s, cams, fb, np.broadcast_to(np.eye(3), (m, 3, 3)).copy()


def test_reprojection_and_angle_of_known_geometry() -> None:
    X, s, cams, _, _ = _scene(5, 4, 1.0)
    err = reprojection_px(X, s, cams)
    assert err.shape == (20,) and err.max() < 2.0
    # a point 4 m straight ahead of two cameras 1 m apart: atan(1/4) between the rays
    c = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    two = Cameras(KR=np.stack([K_VGA, K_VGA]), center_w=c, pose_cov=None, pivot_w=c)
    pair = Sightings(landmark=np.array([0, 0]), camera=np.array([0, 1]),
                     z_px=np.zeros((2, 2)), pixel_var=np.ones(2))  # fmt: skip
    ang = triangulation_angle_deg(np.array([[0.0, 0, 4]]), pair, two)
    assert ang[0] == pytest.approx(np.degrees(np.arctan(0.25)))


def test_an_outlier_sighting_is_dropped_and_the_point_solved_again() -> None:
    X, s, cams, fb, fcov = _scene(30, 8, 1.5, seed=1)
    z = s.z_px.copy()
    bad = np.arange(30) * 8 + 5  # one sighting of every landmark jumps 25 px
    z[bad] += [25.0, -10.0]
    s_bad = Sightings(s.landmark, s.camera, z, s.pixel_var)
    plain = solve_landmarks(30, s_bad, cams, fb, fcov)
    robust = refine_landmarks(30, s_bad, cams, fb, fcov, max_relative_depth_sigma=1.0)
    assert (robust.reason == REASON_CONVERGED).all()
    assert (robust.sightings == 7).all()  # the outlier left out
    e_plain = np.linalg.norm(plain.positions_xyz - X, axis=1)
    e_robust = np.linalg.norm(robust.positions_xyz - X, axis=1)
    assert np.median(e_robust) < 0.5 * np.median(e_plain)
    assert (reprojection_px(robust.positions_xyz, s, cams)[~np.isin(np.arange(240), bad)]
            <= MAX_REPROJECTION_PX).all()  # fmt: skip


def test_a_small_triangulation_angle_is_rejected() -> None:
    # 3 cm of baseline at 3-9 m: well under 1.5 degrees
    X, s, cams, fb, fcov = _scene(10, 6, 0.03, seed=2)
    sol = refine_landmarks(10, s, cams, fb, fcov, min_triangulation_deg=1.5)
    assert not (sol.reason == REASON_CONVERGED).any()
    low = sol.reason == REASON_LOW_ANGLE
    np.testing.assert_array_equal(sol.positions_xyz[low], fb[low])
    # the same points with the check off are kept where the solver converged
    loose = refine_landmarks(10, s, cams, fb, fcov, min_triangulation_deg=0.0)
    assert not (loose.reason == REASON_LOW_ANGLE).any()


def test_an_imprecise_point_is_left_out_of_the_map() -> None:
    X, s, cams, fb, fcov = _scene(40, 6, 0.25, seed=3)
    loose = refine_landmarks(40, s, cams, fb, fcov, max_relative_depth_sigma=1.0)
    rel = relative_depth_sigma(loose.positions_xyz, loose.covariances, s, cams)
    ok = loose.reason == REASON_CONVERGED
    assert ok.all() and rel.min() < 0.02 < rel.max()  # the scene straddles the line
    tight = refine_landmarks(40, s, cams, fb, fcov, max_relative_depth_sigma=0.02)
    np.testing.assert_array_equal(tight.reason == REASON_CONVERGED, rel <= 0.02)
    far = tight.reason == REASON_SHORT_BASELINE
    np.testing.assert_array_equal(tight.positions_xyz[far], fb[far])


def test_the_refinements_faster_solve_finds_the_same_optimum() -> None:
    # one pass with the pose noise at the start and a 1e-6 chi2 tolerance (refine) against
    # batch's two passes to 1e-10, with a pose covariance so that the passes differ
    X, s, cams, fb, fcov = _scene(60, 12, 1.0, seed=4)
    cov = np.diag([4e-4, 4e-4, 4e-4, 1e-5, 1e-5, 1e-5])
    cams = Cameras(cams.KR, cams.center_w, np.broadcast_to(cov, (12, 6, 6)).copy(), cams.pivot_w)
    exact = solve_landmarks(60, s, cams, fb, fcov)
    fast = solve_landmarks(
        60, s, cams, fb, fcov, decrement_tolerance=DECREMENT_TOLERANCE,
        reweight_passes=REWEIGHT_PASSES,
    )  # fmt: skip
    assert REWEIGHT_PASSES == 1 and exact.converged.all() and fast.converged.all()
    assert fast.iterations < exact.iterations
    d = fast.positions_xyz - exact.positions_xyz
    md = np.einsum("mi,mij,mj->m", d, np.linalg.inv(exact.covariances), d)
    assert np.sqrt(md).max() < 0.05  # Mahalanobis distance: a twentieth of sigma
    np.testing.assert_allclose(fast.covariances, exact.covariances, rtol=0.02, atol=1e-12)


def test_the_point_only_solve_is_the_schur_solve_without_drift() -> None:
    rng = np.random.default_rng(5)
    J = rng.standard_normal((50, 8, 3))
    A = np.zeros((50, 5, 5))
    A[:, :3, :3] = J.transpose(0, 2, 1) @ J
    A[:, 3, 3] = A[:, 4, 4] = 1.0 + rng.uniform(0, 1e3, 50)  # any damping λ
    g = np.zeros((50, 5))
    g[:, :3] = rng.standard_normal((50, 3))
    step, C = solve5(A, g)
    step3, C3 = solve5(A, g, drift=False)
    np.testing.assert_array_equal(step3, step)
    np.testing.assert_array_equal(C3, C)


def test_the_feature_budget_sets_the_corner_spacing() -> None:
    assert tracker_for_budget(300) == TrackerParams(max_features=300)
    assert tracker_for_budget(50).min_distance_px == 10
    assert tracker_for_budget(1000).min_distance_px == 5
    assert tracker_for_budget(2000).min_distance_px == 4
    assert tracker_for_budget(100_000).min_distance_px == 3


def test_refined_is_a_method_with_the_batch_interface() -> None:
    bank = make_filter("refined", FilterParams())
    assert bank.method == "refined"


def _reported_relative_sigma(out: Path) -> tuple[np.ndarray, np.ndarray]:
    """Depth σ / depth along the first sighting's ray in the covariance ``refined``'s map
    reports, and whether each landmark is in the map (``updates > 0``)."""
    run = read_run_output(out)
    t = run.methods["refined"].final_map
    rows, exact = run.camera_track.indices(t.first_stamp_ns)
    assert exact.all()
    ray = t.positions_xyz - run.camera_track.positions[rows]
    dist = np.linalg.norm(ray, axis=1)
    a = ray / dist[:, None]
    rel = np.sqrt(np.einsum("mi,mij,mj->m", a, t.covariances, a)) / dist
    return rel, t.updates > 0


def test_run_with_refined_writes_its_own_map(tmp_path: Path) -> None:
    log, out = tmp_path / "short.mcap", tmp_path / "out.mcap"
    sim = ["simulate", str(log), "--seconds", "3", "--fps", "10", "--seed", "4"]
    assert CliRunner().invoke(main, sim).exit_code == 0
    args = ["run", str(log), "-o", str(out), "--method", "batch", "--method", "refined", "-q"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    run = read_run_output(out)
    batch, refined = run.methods["batch"].final_map, run.methods["refined"].final_map
    np.testing.assert_array_equal(batch.ids, refined.ids)
    solved_b, solved_r = batch.updates > 0, refined.updates > 0
    assert 0 < solved_r.sum() <= solved_b.sum()
    # a refined landmark uses at most the sightings batch used (inliers only)
    both = solved_b & solved_r
    assert (refined.updates[both] <= batch.updates[both]).all()
    # the precision line holds in the covariance the map reports (the honest one)
    rel, in_map = _reported_relative_sigma(out)
    assert (rel[in_map] <= MAX_RELATIVE_DEPTH_SIGMA * (1 + 1e-6)).all()
    ev = CliRunner().invoke(main, ["eval", str(out), "--truth", f"{log}.truth.json"])
    assert ev.exit_code == 0, ev.output
    assert "refined" in ev.output


def test_the_final_map_does_not_depend_on_intermediate_tables(tmp_path: Path) -> None:
    """A live track whose latest solve was an intermediate view's (``--map-every 1``: one
    at every image, the last included) is refined again for the final map."""
    log = tmp_path / "short.mcap"
    sim = ["simulate", str(log), "--seconds", "2", "--fps", "10", "--seed", "5"]
    assert CliRunner().invoke(main, sim).exit_code == 0
    maps = []
    for name, extra in (("plain", []), ("every", ["--map-every", "1"])):
        out = tmp_path / f"{name}.mcap"
        args = ["run", str(log), "-o", str(out), "--method", "refined", "-q", *extra]
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 0, result.output
        maps.append(read_run_output(out).methods["refined"].final_map)
    np.testing.assert_array_equal(maps[0].ids, maps[1].ids)
    np.testing.assert_array_equal(maps[0].updates, maps[1].updates)
    np.testing.assert_allclose(maps[0].positions_xyz, maps[1].positions_xyz, rtol=0, atol=1e-9)
