"""LandmarkFilterBank and FilterParams behaviour (API contract for the other modules)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from estimation_helpers import K_VGA, make_pose, project
from scipy.stats import chi2

from ratkf_cli.errors import ConfigError
from ratkf_cli.estimation import (
    FLAG_CHEIRALITY_GUARD,
    FLAG_CORRECTED,
    FLAG_GATED,
    FLAG_NEGATIVE_DEPTH,
    METHODS,
    STATUS_DIVERGED,
    STATUS_LOST,
    STATUS_TRACKED,
    FilterParams,
    LandmarkFilterBank,
    UpdateBatch,
    make_filter,
)
from ratkf_cli.estimation.update import batch_update

IDENTITY = np.eye(3)


def _bank(method: str = "rational", **kw) -> LandmarkFilterBank:
    return make_filter(method, FilterParams(**kw))


def _ids(*values: int) -> np.ndarray:
    return np.array(values, dtype=np.uint64)


# -- FilterParams / make_filter ----------------------------------------------------------


def test_defaults() -> None:
    p = FilterParams()
    assert (p.init_depth_m, p.init_depth_sigma_m, p.pixel_sigma_px) == (3.0, 1.5, 1.0)
    assert p.gate_nis == pytest.approx(chi2.ppf(0.9999, 2)) and p.gate_nis == pytest.approx(
        18.42, abs=0.01
    )
    assert p.gate_min_updates == 3 and p.min_depth_m == 1e-3
    assert METHODS == ("ekf", "rational", "ukf", "idp", "idp-rational", "pf", "batch", "refined")
    assert isinstance(METHODS, tuple)


@pytest.mark.parametrize(
    "field", ["init_depth_m", "init_depth_sigma_m", "pixel_sigma_px", "gate_nis", "min_depth_m"]
)
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "3", True])
def test_params_reject_bad_values(field: str, bad: object) -> None:
    with pytest.raises(ConfigError) as err:
        FilterParams(**{field: bad})
    assert field in str(err.value) and repr(bad) in str(err.value)


@pytest.mark.parametrize("bad", [-1, 1.5, True, "3"])
def test_params_reject_bad_gate_min_updates(bad: object) -> None:
    with pytest.raises(ConfigError, match="gate_min_updates"):
        FilterParams(gate_min_updates=bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [-0.1, 1.0, math.nan])
def test_params_reject_bad_guard_fraction(bad: float) -> None:
    with pytest.raises(ConfigError, match="guard_depth_fraction"):
        FilterParams(guard_depth_fraction=bad)


def test_gate_can_be_disabled_and_numpy_scalars_accepted() -> None:
    p = FilterParams(gate_nis=None, init_depth_m=np.float64(2.0), gate_min_updates=np.int64(1))
    assert p.gate_nis is None


def test_make_filter_unknown_method_lists_known() -> None:
    with pytest.raises(ConfigError) as err:
        make_filter("ukf2", FilterParams())
    assert "'ukf2'" in str(err.value) and "ekf, rational" in str(err.value)
    for m in METHODS:
        assert make_filter(m, FilterParams()).method == m


# -- initialize ----------------------------------------------------------------------------


def test_initialize_on_the_ray_with_a_flat_covariance() -> None:
    bank = _bank(init_depth_m=4.0, init_depth_sigma_m=2.0, pixel_sigma_px=1.5)
    R = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # optical z = world x (ROS body)
    pose = make_pose(R, [1.0, 2.0, 0.5], stamp_ns=123)
    z = np.array([[100.0, 50.0], [320.0, 240.0]])
    raw = np.array([[101.5, 49.0], [320.0, 240.0]], dtype=np.float32)
    assert bank.initialize(_ids(5, 3), z, raw, K_VGA, pose) == 2
    tab = bank.table(_ids(5, 3))
    np.testing.assert_allclose(project(tab.positions_xyz, K_VGA, pose), z, atol=1e-9)
    depth = (tab.positions_xyz - pose.center_w) @ R[:, 2]
    np.testing.assert_allclose(depth, 4.0)
    sigma_across = 1.5 * 4.0 / 500.0
    Juv = 4.0 * R @ np.linalg.inv(K_VGA)[:, :2]  # ∂X₀/∂(u, v) at optical depth 4
    for X, P in zip(tab.positions_xyz, tab.covariances, strict=True):
        e = (X - pose.center_w) / np.linalg.norm(X - pose.center_w)
        assert e @ P @ e == pytest.approx(4.0)
        Pi = np.eye(3) - np.outer(e, e)  # the pixel noise, carried across the ray
        np.testing.assert_allclose(
            P, 1.5**2 * Pi @ Juv @ Juv.T @ Pi + 4.0 * np.outer(e, e), rtol=1e-9, atol=1e-15
        )
    # at the image centre the ray is the optical axis: σ⊥ = σpx d₀ / f in every direction
    w = np.linalg.eigvalsh(tab.covariances[1])
    np.testing.assert_allclose(w, [sigma_across**2, sigma_across**2, 4.0], rtol=1e-9)
    np.testing.assert_array_equal(tab.first_uv, raw)
    assert tab.first_uv.dtype == np.float32
    assert (tab.first_stamp_ns == 123).all() and (tab.sightings == 1).all()
    assert (tab.updates == 0).all() and (tab.last_r == 1.0).all() and (tab.nis == 0.0).all()
    assert (tab.status == STATUS_TRACKED).all()


def test_initialize_ignores_present_and_repeated_ids_and_keeps_id_order() -> None:
    bank = _bank()
    pose = make_pose(IDENTITY, np.zeros(3))
    rng = np.random.default_rng(3)
    all_ids = rng.permutation(2000).astype(np.uint64) * np.uint64(7) + np.uint64(2**40)
    created = 0
    for chunk in np.array_split(all_ids, 7):  # grows past the initial capacity
        z = rng.uniform(0, 640, (chunk.size, 2))
        created += bank.initialize(chunk, z, z, K_VGA, pose)
    assert created == len(bank) == 2000
    z = rng.uniform(0, 640, (4, 2))
    again = np.array([all_ids[0], all_ids[1], 5, 5], dtype=np.uint64)
    assert bank.initialize(again, z, z, K_VGA, pose) == 1  # only 5, once
    assert len(bank) == 2001
    tab = bank.table()
    np.testing.assert_array_equal(tab.ids, np.sort(np.r_[all_ids, np.uint64(5)]))
    sub = bank.table(all_ids[::-97])
    np.testing.assert_array_equal(sub.ids, all_ids[::-97])


def test_initialize_rejects_bad_shapes_and_nan() -> None:
    bank = _bank()
    pose = make_pose(IDENTITY, np.zeros(3))
    with pytest.raises(ValueError, match="z_px"):
        bank.initialize(_ids(1, 2), np.zeros((3, 2)), np.zeros((2, 2)), K_VGA, pose)
    with pytest.raises(ValueError, match="non-finite"):
        bank.initialize(_ids(1), np.array([[np.nan, 1.0]]), np.zeros((1, 2)), K_VGA, pose)
    with pytest.raises(ValueError, match="K"):
        bank.initialize(_ids(1), np.zeros((1, 2)), np.zeros((1, 2)), np.eye(2), pose)
    assert len(bank) == 0


# -- update / mark_lost / table ------------------------------------------------------------


def _two_view_bank(method: str, n: int = 5, **kw):
    """n landmarks at 2 m seen from the origin, then from 0.2 m to the right."""
    bank = _bank(method, init_depth_m=5.0, init_depth_sigma_m=3.0, pixel_sigma_px=0.5, **kw)
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n), np.full(n, 2.0)])
    p0 = make_pose(IDENTITY, np.zeros(3))
    ids = np.arange(10, 10 + n, dtype=np.uint64)
    z0 = project(X, K_VGA, p0)
    bank.initialize(ids, z0, z0, K_VGA, p0)
    return bank, ids, X


def test_update_skips_unknown_lost_and_diverged_and_counts_sightings() -> None:
    bank, ids, X = _two_view_bank("rational")
    bank.mark_lost(ids[:1])
    p1 = make_pose(IDENTITY, [0.2, 0.0, 0.0])
    obs_ids = np.r_[ids, _ids(999), ids[2:3]]  # unknown id and a repeated id
    z = project(X[np.r_[0:5, 2]], K_VGA, p1)
    z = np.vstack([z[:5], [[1.0, 1.0]], z[5:]])
    batch = bank.update(obs_ids, z, K_VGA, p1)
    assert isinstance(batch, UpdateBatch)
    np.testing.assert_array_equal(batch.landmark_ids, ids[1:])
    tab = bank.table(ids)
    np.testing.assert_array_equal(tab.sightings, [2, 2, 2, 2, 2])  # lost: known, not diverged
    np.testing.assert_array_equal(tab.updates, [0, 1, 1, 1, 1])
    assert tab.status[0] == STATUS_LOST
    np.testing.assert_allclose(tab.last_r[1:], batch.r)
    np.testing.assert_allclose(tab.nis[1:], batch.nis)
    # DIVERGED is final: mark_lost does not change it, update ignores it
    bank._status[bank._lookup(ids[1:2])[1]] = STATUS_DIVERGED
    bank.mark_lost(ids[1:3])
    tab = bank.table(ids[1:3])
    assert list(tab.status) == [STATUS_DIVERGED, STATUS_LOST]
    batch = bank.update(ids, project(X, K_VGA, p1), K_VGA, p1)
    np.testing.assert_array_equal(batch.landmark_ids, ids[3:])
    assert bank.table(ids[1:2]).sightings[0] == 2


def test_update_result_fields_and_frame_counts() -> None:
    bank, ids, X = _two_view_bank("rational")
    p1 = make_pose(IDENTITY, [0.2, 0.0, 0.0])
    prior = bank.table(ids)
    batch = bank.update(ids, project(X, K_VGA, p1), K_VGA, p1)
    tab = bank.table(ids)
    axis = p1.optical_axis_w
    np.testing.assert_allclose(batch.depth_before, np.full(5, 5.0))
    np.testing.assert_allclose(batch.depth_after, (tab.positions_xyz - p1.center_w) @ axis)
    np.testing.assert_allclose(
        batch.sigma_depth, np.sqrt(np.einsum("i,nij,j->n", axis, tab.covariances, axis))
    )
    np.testing.assert_allclose(
        batch.innovation, project(X, K_VGA, p1) - project(prior.positions_xyz, K_VGA, p1), atol=1e-9
    )
    np.testing.assert_allclose(prior.positions_xyz, X * 2.5)  # init at depth 5 on the ray
    assert ((batch.r > 0) & (batch.r < 1)).all()  # the first parallax update overshoots
    assert (batch.flags & FLAG_CORRECTED).all()
    np.testing.assert_allclose(batch.r, batch.r_dims.min(axis=1))
    counts = bank.frame_counts(batch, tracked=6, initialized=1)
    assert (counts.tracked, counts.initialized, counts.updated) == (6, 1, 5)
    assert (counts.corrected, counts.rejected, counts.diverged_total) == (5, 0, 0)
    assert counts.mean_r == pytest.approx(batch.r.mean())
    assert counts.mean_nis == pytest.approx(batch.nis.mean())
    empty = bank.update(_ids(), np.zeros((0, 2)), K_VGA, p1)
    assert len(empty) == 0
    c = bank.frame_counts(empty, 0, 0)
    assert (c.updated, c.mean_nis, c.mean_r) == (0, 0.0, 1.0)


def test_table_copies_and_rejects_unknown_ids() -> None:
    bank, ids, _ = _two_view_bank("ekf")
    tab = bank.table()
    tab.positions_xyz[:] = 0.0
    tab.covariances[:] = np.nan
    assert np.isfinite(bank.table().covariances).all()
    assert bank.table().positions_xyz[0, 2] == pytest.approx(5.0)
    with pytest.raises(KeyError, match="999"):
        bank.table(np.r_[ids, _ids(999)])


def test_gate_rejects_only_after_gate_min_updates() -> None:
    bank, ids, X = _two_view_bank("rational", n=1, gate_min_updates=2)
    for k in range(1, 4):
        p = make_pose(IDENTITY, [0.1 * k, 0.0, 0.0])
        bank.update(ids, project(X, K_VGA, p), K_VGA, p)
    before = bank.table()
    assert before.updates[0] == 3
    p = make_pose(IDENTITY, [0.5, 0.0, 0.0])
    batch = bank.update(ids, project(X, K_VGA, p) + 80.0, K_VGA, p)  # an outlier
    after = bank.table()
    assert batch.flags[0] == FLAG_GATED and batch.r[0] == 0.0
    assert batch.nis[0] > bank.params.gate_nis
    np.testing.assert_array_equal(after.positions_xyz, before.positions_xyz)
    np.testing.assert_array_equal(after.covariances, before.covariances)
    assert after.updates[0] == 3 and after.sightings[0] == 5
    assert bank.frame_counts(batch, 1, 0).rejected == 1
    assert bank.frame_counts(batch, 1, 0).updated == 0
    # Without enough updates the same outlier is applied
    fresh, fids, fX = _two_view_bank("rational", n=1, gate_min_updates=2)
    assert not fresh.update(fids, project(fX, K_VGA, p) + 80.0, K_VGA, p).flags[0] & FLAG_GATED


def test_ekf_landmark_behind_the_camera_diverges_for_good() -> None:
    bank = _bank("ekf", init_depth_m=10.0, init_depth_sigma_m=5.0, pixel_sigma_px=1e-3)
    X = np.array([[1.0, 0.0, 4.0]])
    ids = _ids(1)
    p0 = make_pose(IDENTITY, np.zeros(3))
    bank.initialize(ids, project(X, K_VGA, p0), project(X, K_VGA, p0), K_VGA, p0)
    p1 = make_pose(IDENTITY, [3.0, 0.0, 0.0])
    batch = bank.update(ids, project(X, K_VGA, p1), K_VGA, p1)
    assert batch.flags[0] & FLAG_NEGATIVE_DEPTH and batch.depth_after[0] < 0
    assert bank.table().status[0] == STATUS_DIVERGED and bank.diverged_total == 1
    assert bank.frame_counts(batch, 1, 0).diverged_total == 1
    frozen = bank.table()
    batch = bank.update(ids, project(X, K_VGA, p1), K_VGA, p1)
    assert len(batch) == 0 and bank.diverged_total == 1
    np.testing.assert_array_equal(bank.table().positions_xyz, frozen.positions_xyz)


def test_point_at_the_camera_centre_and_behind_are_not_updated_and_never_nan() -> None:
    params = FilterParams(gate_nis=None)
    P = np.tile(np.eye(3), (3, 1, 1))
    x = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1e-4], [0.0, 0.0, -2.0]])
    pose = make_pose(IDENTITY, np.zeros(3))
    z = np.full((3, 2), 320.0)
    for rational in (False, True):
        res = batch_update(x, P, z, K_VGA, pose, params, rational=rational)
        assert np.isfinite(res.nis).all() and np.isfinite(res.innovation).all()
        assert not res.applied.any() and res.diverged.all()
        np.testing.assert_array_equal(res.positions_xyz, x)
        np.testing.assert_array_equal(res.covariances, P)
        assert list(res.flags & FLAG_NEGATIVE_DEPTH) == [
            FLAG_NEGATIVE_DEPTH,
            0,
            FLAG_NEGATIVE_DEPTH,
        ]


def test_overflowing_covariance_keeps_the_last_finite_state() -> None:
    params = FilterParams(gate_nis=None)
    x = np.array([[0.1, 0.0, 2.0], [0.0, 0.1, 3.0]])
    P = np.stack([np.eye(3) * 1e300, np.eye(3) * 1e-2])
    pose = make_pose(IDENTITY, np.zeros(3))
    z = project(x, K_VGA, pose) + 5.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the overflow inside is handled, not warned about
        res = batch_update(x, P, z, K_VGA, pose, params, rational=True)
    assert np.isfinite(res.positions_xyz).all() and np.isfinite(res.covariances).all()
    assert res.diverged[0] and not res.applied[0]
    np.testing.assert_array_equal(res.positions_xyz[0], x[0])
    assert res.applied[1] and not res.diverged[1]


def test_behind_the_anchor_camera_diverges() -> None:
    params = FilterParams(gate_nis=None)
    x = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]])
    P = np.tile(np.eye(3) * 1e-4, (2, 1, 1))
    pose = make_pose(IDENTITY, np.zeros(3))
    anchor_c = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, -1.0]])  # first: point behind it
    anchor_a = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    res = batch_update(
        x,
        P,
        project(x, K_VGA, pose),
        K_VGA,
        pose,
        params,
        rational=True,
        anchor_center_w=anchor_c,
        anchor_axis_w=anchor_a,
    )
    assert list(res.diverged) == [True, False]
    assert not res.flags[0] & FLAG_NEGATIVE_DEPTH  # in front of the current camera


def test_update_rejects_bad_inputs() -> None:
    bank, ids, X = _two_view_bank("rational")
    p1 = make_pose(IDENTITY, [0.2, 0.0, 0.0])
    with pytest.raises(ValueError, match="z_px"):
        bank.update(ids, np.zeros((4, 2)), K_VGA, p1)
    with pytest.raises(ValueError, match="covariance"):
        bank.update(
            ids,
            project(X, K_VGA, p1),
            K_VGA,
            make_pose(IDENTITY, [0.2, 0, 0], covariance=np.eye(3)),
        )
    with pytest.raises(ValueError, match="not finite"):
        bank.update(ids, project(X, K_VGA, p1), K_VGA, make_pose(IDENTITY, [np.nan, 0, 0]))


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.5])
def test_cheirality_guard_keeps_a_depth_margin(fraction: float) -> None:
    """Init at 10 m, true point at 0.5 m: the paper's r lands on it; the guard keeps 10 %."""
    params = FilterParams(
        init_depth_m=10.0,
        init_depth_sigma_m=5.0,
        pixel_sigma_px=1e-3,
        guard_depth_fraction=fraction,
    )
    bank = make_filter("rational", params)
    X = np.array([[0.05, 0.0, 0.5]])
    ids = _ids(1)
    p0 = make_pose(IDENTITY, np.zeros(3))
    bank.initialize(ids, project(X, K_VGA, p0), project(X, K_VGA, p0), K_VGA, p0)
    p1 = make_pose(IDENTITY, [0.05, 0.0, 0.0])
    batch = bank.update(ids, project(X, K_VGA, p1), K_VGA, p1)
    r_paper = batch.r_dims[0].min()
    assert 0 < r_paper < 1
    if fraction * 10.0 < 0.5:
        assert batch.r[0] == r_paper and not batch.flags[0] & FLAG_CHEIRALITY_GUARD
        np.testing.assert_allclose(bank.table().positions_xyz[0], X[0], atol=1e-4)
    else:
        assert batch.flags[0] & FLAG_CHEIRALITY_GUARD and batch.flags[0] & FLAG_CORRECTED
        assert 0 < batch.r[0] < r_paper
        assert batch.depth_after[0] == pytest.approx(fraction * 10.0, rel=1e-9)
    assert bank.table().status[0] == STATUS_TRACKED


@pytest.mark.parametrize("method", ["rational", "idp-rational"])
def test_lookup_same_for_dense_and_sparse_ids(method: str) -> None:
    """The direct id → row table (dense ids) and the sorted index (sparse) agree."""
    pose0 = make_pose(IDENTITY, [0.0, 0.0, 0.0])
    pose1 = make_pose(IDENTITY, [0.1, 0.0, 0.0], stamp_ns=1)
    z0 = np.array([[300.0, 200.0], [340.0, 260.0], [320.0, 240.0]])
    results = []
    for big in (7, 2**40):  # 7: table kept; 2⁴⁰: ids too sparse, table dropped
        bank = _bank(method)
        bank.initialize(_ids(1, 3), z0[:2], z0[:2], K_VGA, pose0)
        bank.initialize(np.array([big], dtype=np.uint64), z0[2:], z0[2:], K_VGA, pose0)
        assert (bank._row_of_id is None) == (big != 7)
        ids = np.array([big, 2**64 - 1, 3, 2, 1, 2**63 + 1], dtype=np.uint64)
        z = np.array([[321.0, 240.0], [0, 0], [341.0, 260.0], [0, 0], [301.0, 200.0], [0, 0]])
        batch = bank.update(ids, z, K_VGA, pose1)
        assert batch.landmark_ids.tolist() == [big, 3, 1]
        results.append(bank.table(_ids(1, 3)))
    np.testing.assert_array_equal(results[0].positions_xyz, results[1].positions_xyz)
    np.testing.assert_array_equal(results[0].sightings, [2, 2])


def test_default_gate_is_the_chi2_quantile() -> None:
    from scipy.stats import chi2

    from ratkf_cli.estimation.params import DEFAULT_GATE_NIS

    assert abs(DEFAULT_GATE_NIS - chi2.ppf(0.9999, 2)) < 1e-9
