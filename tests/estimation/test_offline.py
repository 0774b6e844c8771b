"""``batch``: the multi-view least-squares reference (solver and bank)."""

from __future__ import annotations

import numpy as np
import pytest
from estimation_helpers import K_VGA, make_pose, project
from scipy.spatial.transform import Rotation

from ratkf_cli.estimation import (
    FILTER_METHODS,
    FLAG_NOT_CONVERGED,
    METHODS,
    STATUS_LOST,
    STATUS_TRACKED,
    FilterParams,
    make_filter,
)
from ratkf_cli.estimation.offline import (
    REASON_BEHIND_CAMERA,
    REASON_CONVERGED,
    REASON_FEW_SIGHTINGS,
    REASON_SHORT_BASELINE,
    Cameras,
    Sightings,
    solve_landmarks,
)
from ratkf_cli.estimation.params import FilterParams as _FP

POSE_COV = np.diag([4e-6] * 3 + [3e-6] * 3)  # 2 mm, 0.1 degree


def _cameras(n_cam: int, baseline: float, rng: np.random.Generator, cov=None) -> Cameras:
    R = Rotation.from_euler("xyz", rng.normal(scale=0.03, size=(n_cam, 3))).as_matrix()
    t = np.column_stack(
        [np.linspace(0.0, baseline, n_cam), rng.normal(scale=0.1 * baseline, size=(n_cam, 2))]
    )
    return Cameras(
        KR=np.einsum("ij,ckj->cik", K_VGA, R),
        center_w=t,
        pose_cov=None if cov is None else np.broadcast_to(cov, (n_cam, 6, 6)).copy(),
        pivot_w=t + np.array([0.0, 0.3, -0.2]),
    )


def _project(X: np.ndarray, cams: Cameras, lm: np.ndarray, cam: np.ndarray) -> np.ndarray:
    ND = np.einsum("sij,sj->si", cams.KR[cam], X[lm] - cams.center_w[cam])
    return ND[:, :2] / ND[:, 2:3]


def _points(m: int, rng: np.random.Generator) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(-2, 3, m), rng.uniform(-1.5, 1.5, m), rng.uniform(3.0, 9.0, m)]
    )


def _fallback(m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.tile([0.0, 0.0, 3.0], (m, 1)), np.broadcast_to(np.eye(3), (m, 3, 3)).copy()


def _problem(X, cams, n_views, rng, noise=0.0, shuffle=True):
    m = X.shape[0]
    lm = np.repeat(np.arange(m), n_views)
    cam = np.tile(np.arange(n_views), m)
    if shuffle:  # any order of sightings
        order = rng.permutation(lm.shape[0])
        lm, cam = lm[order], cam[order]
    z = _project(X, cams, lm, cam) + noise * rng.standard_normal((lm.shape[0], 2))
    return Sightings(lm, cam, z, np.full(lm.shape[0], noise**2 if noise > 0 else 1.0))


@pytest.mark.parametrize("with_pose_cov", [False, True])
@pytest.mark.parametrize("n_views", [2, 5, 20])
def test_noise_free_sightings_give_the_point_to_1e9(with_pose_cov: bool, n_views: int) -> None:
    rng = np.random.default_rng(n_views)
    X = _points(300, rng)
    cams = _cameras(n_views, 1.0, rng, POSE_COV if with_pose_cov else None)
    # start from a bad DLT: pixels far off would be caught; here the DLT is exact, so also
    # check LM from the fallback alone by giving it a problem with a perturbed start
    sol = solve_landmarks(300, _problem(X, cams, n_views, rng), cams, *_fallback(300))
    assert (sol.reason == REASON_CONVERGED).all()
    assert np.abs(sol.positions_xyz - X).max() < 1e-9
    assert (sol.sightings == n_views).all()
    assert np.isfinite(sol.covariances).all()
    np.testing.assert_allclose(sol.covariances, sol.covariances.transpose(0, 2, 1), atol=1e-15)
    assert (np.linalg.eigvalsh(sol.covariances) > 0).all()


def test_levenberg_marquardt_reaches_1e9_from_the_fallback_point() -> None:
    """With the DLT start unusable (all rows the same pixel), LM from the fallback point."""
    from dataclasses import replace

    from ratkf_cli.estimation import offline, offline_kernels

    rng = np.random.default_rng(5)
    X = _points(200, rng)
    cams = _cameras(8, 1.5, rng, POSE_COV)
    prob = _problem(X, cams, 8, rng, shuffle=False)
    fb = np.zeros((200, 5))  # θ = (point, drift velocity 0)
    fb[:, :3] = X + rng.normal(scale=0.3, size=X.shape)  # a start 30 cm off, in front
    s, _, _ = offline_kernels.gather(prob, cams, 200)
    s = replace(s, w=offline_kernels.weights(fb, s))
    ev = offline_kernels.evaluate(fb, s)
    Xs, _, done, it = offline._levenberg_marquardt(fb, ev, s, np.zeros(200, bool), 1e-3, 60)
    assert done.all() and it < 60
    # frozen weights of the start: the same minimum (noise-free: every weight fits)
    assert np.abs(Xs[:, :3] - X).max() < 1e-9 and (Xs[:, 3:] == 0).all()


def _monte_carlo(with_pose: bool, trials: int = 2000):
    """2,000 noisy repetitions of one landmark seen by 6 cameras, solved at once."""
    rng = np.random.default_rng(11)
    n_views = 6
    cams1 = _cameras(n_views, 1.2, rng, POSE_COV if with_pose else None)
    Xtrue = np.array([[0.4, -0.2, 5.0]])
    sigma = 1.0
    lm = np.repeat(np.arange(trials), n_views)
    # every trial has its own copy of the cameras, perturbed by the pose noise
    cam = np.arange(trials * n_views)
    KR = np.tile(cams1.KR, (trials, 1, 1))
    t = np.tile(cams1.center_w, (trials, 1))
    pivot = np.tile(cams1.pivot_w, (trials, 1))
    X = np.repeat(Xtrue, trials, axis=0)
    z_cam_true_KR, z_cam_true_t = KR.copy(), t.copy()
    if with_pose:
        d = rng.multivariate_normal(np.zeros(6), POSE_COV, size=trials * n_views)
        # the perturbation of CameraPose: R' = exp(δθ) R, t' = pivot + exp(δθ)(t − pivot) + δt
        dR = Rotation.from_rotvec(d[:, 3:]).as_matrix()
        R = np.einsum("ij,cjk->cik", np.linalg.inv(K_VGA), KR).transpose(0, 2, 1)
        R_true = np.einsum("cij,cjk->cik", dR, R)
        z_cam_true_KR = np.einsum("ij,ckj->cik", K_VGA, R_true)
        z_cam_true_t = pivot + np.einsum("cij,cj->ci", dR, t - pivot) + d[:, :3]
    true_cams = Cameras(z_cam_true_KR, z_cam_true_t, None, pivot)
    z = _project(X, true_cams, lm, cam) + sigma * rng.standard_normal((lm.shape[0], 2))
    cams = Cameras(
        KR, t, None if not with_pose else np.broadcast_to(POSE_COV, (KR.shape[0], 6, 6)), pivot
    )
    sol = solve_landmarks(
        trials,
        Sightings(lm, cam, z, np.full(lm.shape[0], sigma**2)),
        cams,
        *_fallback(trials),
    )
    assert (sol.reason == REASON_CONVERGED).all()
    return sol, Xtrue[0]


@pytest.mark.parametrize("with_pose", [False, True])
def test_covariance_matches_the_monte_carlo_spread_within_10_percent(with_pose: bool) -> None:
    sol, Xtrue = _monte_carlo(with_pose)
    err = sol.positions_xyz - Xtrue
    spread = np.cov(err.T)
    predicted = sol.covariances.mean(axis=0)
    # variances along the predicted principal axes, and the whole matrix whitened
    lam, vec = np.linalg.eigh(predicted)
    measured = np.einsum("ia,ij,ja->a", vec, spread, vec)
    np.testing.assert_allclose(measured / lam, 1.0, atol=0.10)
    L = np.linalg.cholesky(np.linalg.inv(predicted))
    white = L.T @ spread @ L
    assert np.abs(np.linalg.eigvalsh(white) - 1.0).max() < 0.10
    # the mean is unbiased to well within its spread, and ANEES ≈ 3
    assert np.all(np.abs(err.mean(axis=0)) < 4 * np.sqrt(np.diag(spread) / err.shape[0]) + 1e-4)
    nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(sol.covariances), err)
    assert abs(nees.mean() / 3.0 - 1.0) < 0.10


def test_two_views_converge_and_one_view_is_few_sightings() -> None:
    rng = np.random.default_rng(3)
    X = _points(50, rng)
    cams = _cameras(2, 1.0, rng)
    sol = solve_landmarks(50, _problem(X, cams, 2, rng, noise=0.5), cams, *_fallback(50))
    assert (sol.reason == REASON_CONVERGED).all()
    rel = np.linalg.norm(sol.positions_xyz - X, axis=1) / X[:, 2]
    assert np.median(rel) < 0.05
    # the fit has 1 degree of freedom (4 residuals, 3 unknowns): cost ~ χ²₁
    assert 0.3 < np.mean(sol.cost) < 3.0
    one = Sightings(np.array([0]), np.array([0]), np.array([[320.0, 240.0]]), np.ones(1))
    fb, fc = _fallback(1)
    sol1 = solve_landmarks(1, one, cams, fb, fc)
    assert sol1.reason[0] == REASON_FEW_SIGHTINGS
    np.testing.assert_array_equal(sol1.positions_xyz, fb)
    np.testing.assert_array_equal(sol1.covariances, fc)
    # a landmark without sightings too
    sol0 = solve_landmarks(2, one, cams, *_fallback(2))
    assert sol0.reason.tolist() == [REASON_FEW_SIGHTINGS, REASON_FEW_SIGHTINGS]


def test_near_zero_baseline_is_not_converged_and_keeps_the_fallback() -> None:
    rng = np.random.default_rng(4)
    X = _points(400, rng)
    for baseline in (0.0, 1e-4):
        cams = _cameras(10, baseline, rng)
        if baseline == 0.0:
            cams = Cameras(cams.KR, np.zeros((10, 3)), None, np.zeros((10, 3)))
        fb, fc = _fallback(400)
        sol = solve_landmarks(400, _problem(X, cams, 10, rng, noise=1.0), cams, fb, fc)
        assert (sol.reason == REASON_SHORT_BASELINE).all(), np.bincount(sol.reason)
        np.testing.assert_array_equal(sol.positions_xyz, fb)  # never a wild point
        np.testing.assert_array_equal(sol.covariances, fc)
        assert np.isfinite(sol.sigma_depth_last).all()
    # a short but usable baseline: the far points are short-baseline, the near ones not
    cams = _cameras(10, 0.05, rng)
    sol = solve_landmarks(400, _problem(X, cams, 10, rng, noise=1.0), cams, *_fallback(400))
    conv = sol.reason == REASON_CONVERGED
    assert conv.any() and (~conv).any()
    assert X[conv, 2].mean() < X[~conv, 2].mean()
    sd = np.sqrt(np.einsum("i,nij,j->n", [0, 0, 1.0], sol.covariances[conv], [0, 0, 1.0]))
    assert (sd <= 0.25 * sol.positions_xyz[conv, 2] * 1.05).all()


def test_a_point_behind_the_cameras_never_comes_out_behind() -> None:
    """Pixels of points behind every camera (the DLT finds them behind): the estimate
    stays in front of every camera, reported as not converged."""
    rng = np.random.default_rng(6)
    X = _points(100, rng)
    X[:, 2] *= -1.0  # behind
    cams = _cameras(6, 1.0, rng)
    fb, fc = _fallback(100)
    sol = solve_landmarks(100, _problem(X, cams, 6, rng), cams, fb, fc)
    depth = np.einsum("ci,ni->nc", cams.KR[:, 2], sol.positions_xyz) - np.einsum(
        "ci,ci->c", cams.KR[:, 2], cams.center_w
    )
    assert (depth > 0).all()
    assert (sol.reason != REASON_CONVERGED).all()
    assert set(sol.reason.tolist()) <= {REASON_BEHIND_CAMERA, REASON_SHORT_BASELINE}
    np.testing.assert_array_equal(sol.positions_xyz, fb)


# -- the bank ---------------------------------------------------------------------------


def test_batch_is_a_method_but_not_a_filter() -> None:
    assert "batch" in METHODS and "batch" not in FILTER_METHODS
    assert set(FILTER_METHODS) | {"batch", "refined"} == set(METHODS)
    assert make_filter("batch", FilterParams()).method == "batch"


def _track_scene(n: int = 40, frames: int = 12, noise: float = 0.5, seed: int = 0):
    rng = np.random.default_rng(seed)
    uv = rng.uniform([40, 40], [600, 440], size=(n, 2))
    truth = np.column_stack([uv, np.ones(n)]) @ np.linalg.inv(K_VGA).T * 4.0
    poses = [
        make_pose(np.eye(3), [0.1 * k, 0.02 * k, 0.0], covariance=POSE_COV * 0.1, stamp_ns=k)
        for k in range(frames)
    ]
    z = [project(truth, K_VGA, p) + noise * rng.standard_normal((n, 2)) for p in poses]
    return truth, poses, z


def test_bank_solves_a_track_when_it_ends_and_the_rest_when_asked() -> None:
    truth, poses, z = _track_scene()
    n = truth.shape[0]
    params = _FP(init_depth_m=6.0, init_depth_sigma_m=3.0, pixel_sigma_px=0.5)
    bank = make_filter("batch", params)
    ids = np.arange(n, dtype=np.uint64)
    bank.initialize(ids, z[0], z[0], K_VGA, poses[0])
    first = bank.table()
    assert (first.updates == 0).all() and (first.sightings == 1).all()
    for k in range(1, 8):
        batch = bank.update(ids, z[k], K_VGA, poses[k])
        assert len(batch) == 0  # a sighting is no update
    # tracks 0..9 end: solved now, their diagnostics come with the next update
    bank.mark_lost(ids[:10])
    batch = bank.update(ids[10:], z[8][10:], K_VGA, poses[8])
    assert batch.landmark_ids.tolist() == list(range(10))
    assert (batch.r == 1.0).all() and not (batch.flags & FLAG_NOT_CONVERGED).any()
    assert (batch.sigma_depth > 0).all() and (batch.depth_after > 0).all()
    lost = bank.table(ids[:10])
    assert (lost.status == STATUS_LOST).all() and (lost.updates == 8).all()
    assert np.median(np.linalg.norm(lost.positions_xyz - truth[:10], axis=1)) < 0.05
    # a further update does not touch the ended tracks
    before = bank.table(ids[:10]).positions_xyz
    bank.update(ids, z[9], K_VGA, poses[9])
    np.testing.assert_array_equal(bank.table(ids[:10]).positions_xyz, before)
    tab = bank.table()
    assert (tab.status[10:] == STATUS_TRACKED).all() and (tab.updates[10:] == 10).all()
    err = np.linalg.norm(tab.positions_xyz - truth, axis=1)
    assert np.median(err) < 0.05
    # the same solve as the solver on the same sightings
    d = tab.positions_xyz - truth
    nees = np.einsum("ni,nij,nj->n", d, np.linalg.inv(tab.covariances), d)
    assert 1.0 < nees.mean() < 6.0
    assert (tab.nis[10:] > 0).all() and np.median(tab.nis[10:]) < 4.0


def test_bank_with_tracker_drift_weighs_late_sightings_less() -> None:
    truth, poses, z = _track_scene(frames=10, seed=2)
    ids = np.arange(truth.shape[0], dtype=np.uint64)
    tabs = []
    for drift in (0.0, 2.0):
        bank = make_filter("batch", _FP(pixel_sigma_px=0.5, tracker_drift_px=drift))
        bank.initialize(ids, z[0], z[0], K_VGA, poses[0])
        for k in range(1, 10):
            bank.update(ids, z[k], K_VGA, poses[k])
        tabs.append(bank.table())
    # more noise assumed: larger covariances, same landmarks
    assert (
        np.trace(tabs[1].covariances, axis1=1, axis2=2)
        > np.trace(tabs[0].covariances, axis1=1, axis2=2)
    ).all()


def test_bank_short_track_keeps_the_initial_state_and_flags_it() -> None:
    params = _FP(init_depth_m=5.0)
    bank = make_filter("batch", params)
    ids = np.arange(3, dtype=np.uint64)
    p0 = make_pose(np.eye(3), np.zeros(3))
    z = np.array([[100.0, 100.0], [320.0, 240.0], [500.0, 400.0]])
    bank.initialize(ids, z, z, K_VGA, p0)
    init = bank.table()
    # the camera did not move: no depth
    bank.update(ids, z + 0.1, K_VGA, make_pose(np.eye(3), np.zeros(3), stamp_ns=1))
    bank.mark_lost(ids)
    batch = bank.update(np.empty(0, np.uint64), np.empty((0, 2)), K_VGA, p0)
    assert (batch.flags & FLAG_NOT_CONVERGED).all()
    tab = bank.table()
    np.testing.assert_array_equal(tab.positions_xyz, init.positions_xyz)
    np.testing.assert_array_equal(tab.covariances, init.covariances)
    assert (tab.updates == 0).all() and (tab.status == STATUS_LOST).all()
    counts = bank.frame_counts(batch, tracked=0, initialized=0)
    assert counts.updated == 3 and counts.rejected == 0


def test_bank_compacts_the_sightings_of_ended_tracks() -> None:
    """Many short tracks over many images: memory stays that of the live tracks."""
    rng = np.random.default_rng(9)
    bank = make_filter("batch", _FP(pixel_sigma_px=0.5))
    points: dict[int, np.ndarray] = {}
    next_id = 0
    live: list[int] = []
    for k in range(200):
        pose = make_pose(np.eye(3), [0.02 * k, 0.0, 0.0], stamp_ns=k)

        def seen(ids: list[int], pose=pose) -> np.ndarray:
            X = np.array([points[i] for i in ids])
            return project(X, K_VGA, pose) + 0.5 * rng.standard_normal((len(ids), 2))

        if live:
            bank.update(np.array(live, np.uint64), seen(live), K_VGA, pose)
        new = list(range(next_id, next_id + 30))
        next_id += 30
        for i in new:
            points[i] = np.array([0.02 * k + rng.uniform(-2, 2), rng.uniform(-1, 1), 5.0])
        z = seen(new)
        bank.initialize(np.array(new, np.uint64), z, z, K_VGA, pose)
        live += new
        if len(live) > 90:
            bank.mark_lost(np.array(live[:30], np.uint64))
            live = live[30:]
    assert bank._n_obs < 10_000 and bank._n_cam < 150
    assert len(bank) == next_id
    tab = bank.table()
    truth = np.array([points[i] for i in range(next_id)])
    ok = tab.updates > 0
    assert ok.mean() > 0.7
    d = tab.positions_xyz[ok] - truth[ok]
    nees = np.einsum("ni,nij,nj->n", d, np.linalg.inv(tab.covariances[ok]), d)
    assert 1.5 < np.median(nees) < 3.5  # χ²₃ median: 2.37


def test_drift_velocity_model_covariance_matches_the_monte_carlo_spread() -> None:
    """Sightings off by ``age × v`` (``v ~ N(0, δ² I)`` per track) plus white noise: with
    ``drift_px`` the point's covariance (marginal over ``v``) matches the spread; the
    white model with the same marginal variance per sighting is overconfident."""
    rng = np.random.default_rng(21)
    trials, n_views, delta, sigma = 2000, 12, 0.3, 0.5
    cams1 = _cameras(n_views, 1.0, rng)
    cams = Cameras(
        np.tile(cams1.KR, (trials, 1, 1)),
        np.tile(cams1.center_w, (trials, 1)),
        None,
        np.tile(cams1.pivot_w, (trials, 1)),
    )
    Xtrue = np.array([0.3, 0.1, 5.0])
    lm = np.repeat(np.arange(trials), n_views)
    cam = np.arange(trials * n_views)
    age = np.tile(np.arange(n_views, dtype=np.float64), trials)
    v = rng.normal(scale=delta, size=(trials, 2))
    z = _project(np.tile(Xtrue, (trials, 1)), cams, lm, cam) + age[:, None] * v[lm]
    z += sigma * rng.standard_normal(z.shape)
    fb, fc = _fallback(trials)
    drift = solve_landmarks(
        trials,
        Sightings(lm, cam, z, np.full(lm.shape[0], sigma**2), age),
        cams,
        fb,
        fc,
        drift_px=delta,
        max_relative_depth_sigma=10.0,
    )
    white = solve_landmarks(
        trials,
        Sightings(lm, cam, z, sigma**2 + (delta * age) ** 2),
        cams,
        fb,
        fc,
        max_relative_depth_sigma=10.0,
    )
    for sol, lo, hi in ((drift, 0.9, 1.1), (white, 1.3, np.inf)):
        assert (sol.reason == REASON_CONVERGED).all()
        err = sol.positions_xyz - Xtrue
        nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(sol.covariances), err)
        assert lo < nees.mean() / 3.0 < hi, nees.mean() / 3.0
