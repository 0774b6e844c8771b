"""Every method behind ``make_filter``: same interface, Cartesian tables, never a NaN."""

from __future__ import annotations

import numpy as np
import pytest
from estimation_helpers import make_pose, project
from stack_wrappers import ukf_batch_update

from ratkf_cli.errors import ConfigError
from ratkf_cli.estimation import (
    FILTER_METHODS,
    FLAG_CHEIRALITY_GUARD,
    METHODS,
    STATUS_DIVERGED,
    FilterParams,
    make_filter,
)
from ratkf_cli.estimation.idp_coords import idp_to_xyz, xyz_to_idp
from ratkf_cli.estimation.noise import pixel_variance

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def test_methods_list_and_unknown_method() -> None:
    assert METHODS == ("ekf", "rational", "ukf", "idp", "idp-rational", "pf", "batch", "refined")
    with pytest.raises(ConfigError, match="unknown method 'foo'.*idp-rational"):
        make_filter("foo", FilterParams())


def _scenario(method: str, init_depth: float, seed: int = 0, n: int = 60):
    rng = np.random.default_rng(seed)
    uv = rng.uniform([40, 40], [600, 440], size=(n, 2))
    depth = 4.0
    truth = np.column_stack([uv, np.ones(n)]) @ np.linalg.inv(K).T * depth
    bank = make_filter(
        method,
        FilterParams(init_depth_m=init_depth, init_depth_sigma_m=init_depth / 2, pf_particles=300),
    )
    ids = np.arange(n, dtype=np.uint64)
    cov = np.diag([1e-6] * 3 + [1e-7] * 3)
    pose0 = make_pose(np.eye(3), np.zeros(3), covariance=cov)
    z0 = project(truth, K, pose0) + rng.normal(scale=1.0, size=(n, 2))
    assert bank.initialize(ids, z0, z0, K, pose0) == n
    tab0 = bank.table()
    np.testing.assert_allclose(project(tab0.positions_xyz, K, pose0), z0, atol=1e-6)
    for k in range(1, 9):
        pose = make_pose(np.eye(3), [0.15 * k, 0.02 * k, 0.0], covariance=cov, stamp_ns=k)
        z = project(truth, K, pose) + rng.normal(scale=1.0, size=(n, 2))
        batch = bank.update(ids, z, K, pose)
        assert len(batch) == n and np.isfinite(batch.nis).all()
        counts = bank.frame_counts(batch, tracked=n, initialized=0)
        assert counts.updated <= n
    return bank, truth


@pytest.mark.parametrize("method", FILTER_METHODS)  # batch: tests/estimation/test_offline.py
def test_every_method_gives_finite_cartesian_tables_and_converges(method: str) -> None:
    bank, truth = _scenario(method, init_depth=6.0)
    tab = bank.table()
    assert len(bank) == 60 and tab.positions_xyz.shape == (60, 3)
    assert np.isfinite(tab.positions_xyz).all() and np.isfinite(tab.covariances).all()
    np.testing.assert_allclose(tab.covariances, tab.covariances.transpose(0, 2, 1), atol=1e-12)
    assert (np.linalg.eigvalsh(tab.covariances).min(axis=1) > -1e-12).all()
    err = np.linalg.norm(tab.positions_xyz - truth, axis=1)
    assert np.median(err) < 0.1, method
    assert bank.diverged_total == 0
    bank.mark_lost(np.arange(5, dtype=np.uint64))
    assert (bank.table().status[:5] == 1).all()


def test_idp_conversion_is_exact_and_its_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    from scipy.spatial.transform import Rotation

    R0 = Rotation.random(4, random_state=2).as_matrix()
    c0 = rng.normal(size=(4, 3))
    y = np.column_stack(
        [rng.uniform(-0.5, 0.5, 4), rng.uniform(-0.5, 0.5, 4), rng.uniform(0.1, 1.0, 4)]
    )
    P = np.broadcast_to(np.diag([1e-4, 2e-4, 1e-3]), (4, 3, 3)).copy()
    X, Px = idp_to_xyz(y, P, R0, c0)
    y_back, Jy = xyz_to_idp(X, R0, c0)
    np.testing.assert_allclose(y_back, y, atol=1e-12)
    eps = 1e-7
    J = np.stack(
        [(idp_to_xyz(y + eps * np.eye(3)[j], P, R0, c0)[0] - X) / eps for j in range(3)], axis=2
    )
    np.testing.assert_allclose(J @ P @ J.transpose(0, 2, 1), Px, rtol=1e-4, atol=1e-12)
    np.testing.assert_allclose(Jy @ J, np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-5)


def test_idp_conversion_matches_the_stack_formula_and_the_bank_table() -> None:
    """The component-row conversion == the former (M, 3, 3) formula, to rounding; the
    bank's table is that conversion of its stored state."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    m = 50
    R0 = Rotation.random(m, random_state=4).as_matrix()
    c0 = rng.normal(size=(m, 3))
    y = np.column_stack(
        [rng.uniform(-0.5, 0.5, m), rng.uniform(-0.5, 0.5, m), rng.uniform(-0.1, 2.0, m)]
    )
    A = rng.normal(size=(m, 3, 3)) * 10.0 ** rng.uniform(-3, 0, (m, 3, 1))
    P = A @ A.transpose(0, 2, 1)
    X, Px = idp_to_xyz(y, P, R0, c0)
    rho = np.maximum(y[:, 2], 1e-6)
    ray = np.einsum("mij,mj->mi", R0, np.column_stack((y[:, 0], y[:, 1], np.ones(m))))
    J = np.concatenate(
        (R0[:, :, :2] / rho[:, None, None], -(ray / (rho * rho)[:, None])[:, :, None]), axis=2
    )
    ref = J @ P @ J.transpose(0, 2, 1)
    np.testing.assert_allclose(X, c0 + ray / rho[:, None], rtol=1e-14, atol=1e-14 * np.abs(X).max())
    scale = np.abs(ref).max(axis=(1, 2))[:, None, None]
    assert (np.abs(Px - 0.5 * (ref + ref.transpose(0, 2, 1))) <= 1e-14 * scale).all()
    np.testing.assert_array_equal(Px, Px.transpose(0, 2, 1))
    assert Px.flags.c_contiguous and X.flags.c_contiguous
    # one landmark at a time: the same values
    for i in range(0, m, 7):
        Xi, Pi = idp_to_xyz(y[i : i + 1], P[i : i + 1], R0[i : i + 1], c0[i : i + 1])
        np.testing.assert_array_equal(Xi[0], X[i])
        np.testing.assert_array_equal(Pi[0], Px[i])
    bank = make_filter("idp-rational", FilterParams())
    K = np.array([[400.0, 0, 320], [0, 400, 240], [0, 0, 1]])
    pose = make_pose(np.eye(3), np.zeros(3))
    uv = rng.uniform(0, 480, (20, 2))
    bank.initialize(np.arange(20, dtype=np.uint64), uv, uv, K, pose)
    tab = bank.table(np.arange(20, dtype=np.uint64)[::-1])
    Xb, Pb = idp_to_xyz(
        bank._x[:20], bank._get_P(np.arange(20)), bank._R0[:20], bank._anchor_center[:20]
    )
    np.testing.assert_array_equal(tab.positions_xyz, Xb[::-1])
    np.testing.assert_array_equal(tab.covariances, Pb[::-1])


def test_idp_table_is_finite_at_infinity() -> None:
    bank = make_filter("idp", FilterParams())
    ids = np.array([1], dtype=np.uint64)
    bank.initialize(
        ids,
        np.array([[320.0, 240.0]]),
        np.array([[320.0, 240.0]]),
        K,
        make_pose(np.eye(3), np.zeros(3)),
    )
    bank._x[0, 2] = 0.0  # a landmark estimated at infinity
    tab = bank.table()
    assert np.isfinite(tab.positions_xyz).all() and np.isfinite(tab.covariances).all()


def test_ukf_sigma_points_behind_the_camera_are_handled_without_nan() -> None:
    # a long ellipsoid along the optical axis: ±√3 σ reaches behind the camera
    X = np.array([[0.0, 0.0, 2.0]])
    P = np.diag([1e-4, 1e-4, 9.0])[None]
    pose = make_pose(np.eye(3), [0.3, 0.0, 0.0])
    z = project(np.array([[0.0, 0.0, 1.5]]), K, pose)
    res = ukf_batch_update(X, P, z, K, pose, FilterParams(gate_nis=None))
    assert res.applied[0] and res.flags[0] & FLAG_CHEIRALITY_GUARD
    assert np.isfinite(res.positions_xyz).all() and np.isfinite(res.covariances).all()
    assert res.depth_after[0] > 0


def test_pixel_variance_grows_with_track_age() -> None:
    assert pixel_variance(FilterParams(), np.array([3])) is None
    v = pixel_variance(FilterParams(pixel_sigma_px=1.0, tracker_drift_px=0.5), np.array([0, 1, 4]))
    np.testing.assert_allclose(v, [1.0, 1.25, 5.0])
    with pytest.raises(ConfigError, match="tracker_drift_px"):
        FilterParams(tracker_drift_px=-1.0)


def test_pose_covariance_widens_the_initial_ellipsoid_across_the_ray() -> None:
    z = np.array([[320.0, 240.0]])
    sizes = []
    for cov in (None, np.diag([1e-4] * 3 + [1e-5] * 3)):
        bank = make_filter("rational", FilterParams(init_depth_m=5.0))
        bank.initialize(
            np.array([1], dtype=np.uint64),
            z,
            z,
            K,
            make_pose(np.eye(3), np.zeros(3), covariance=cov),
        )
        sizes.append(bank.table().covariances[0, 0, 0])
    assert sizes[1] > sizes[0] + 1e-4  # position variance 1e-4 m² and rotation · depth²


def test_pf_is_reproducible_with_its_seed() -> None:
    a, _ = _scenario("pf", 6.0)
    b, _ = _scenario("pf", 6.0)
    np.testing.assert_array_equal(a.table().positions_xyz, b.table().positions_xyz)


@pytest.mark.parametrize("method", ["idp", "idp-rational"])
def test_idp_methods_are_consistent_from_a_near_start(method: str) -> None:
    bank, truth = _scenario(method, init_depth=4.0 / 3.0, n=200)
    tab = bank.table()
    e = tab.positions_xyz - truth
    nees = np.einsum("mi,mi->m", e, np.linalg.solve(tab.covariances, e[:, :, None])[:, :, 0])
    assert 0.5 < nees.mean() / 3 < 1.6
    assert not (tab.status == STATUS_DIVERGED).any()
