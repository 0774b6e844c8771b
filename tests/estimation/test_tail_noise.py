"""Honest tails (issue 20): the drift as a consider parameter and the residual factor."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from estimation_helpers import K_VGA, make_pose, project

from ratkf_cli.errors import ConfigError
from ratkf_cli.estimation import FilterParams, make_filter
from ratkf_cli.estimation.noise import variance_factor, white_residual_sq

POSE_COV = np.diag([1e-6] * 3 + [1e-6] * 3)


def _run(method: str, drift_v: np.ndarray, n_img: int = 12, **kw):
    """Landmarks at 3 m seen by a camera moving sideways; sighting k sees h + k v."""
    params = FilterParams(init_depth_m=2.8, init_depth_sigma_m=1.0, tracker_drift_px=0.2, **kw)
    bank = make_filter(method, params)
    rng = np.random.default_rng(3)
    n = 8
    X = np.column_stack([rng.uniform(-0.6, 0.6, n), rng.uniform(-0.4, 0.4, n), np.full(n, 3.0)])
    ids = np.arange(n, dtype=np.uint64)
    for k in range(n_img):
        pose = make_pose(np.eye(3), np.array([0.05 * k, 0.0, 0.0]), POSE_COV)
        z = project(X, K_VGA, pose) + k * drift_v
        if k == 0:
            bank.initialize(ids, z, z, K_VGA, pose)
        else:
            bank.update(ids, z, K_VGA, pose)
    return bank.table(ids), X


@pytest.mark.parametrize("method", ["ekf", "rational", "idp", "ukf"])
def test_consider_covariance_predicts_the_shift_a_drift_causes(method: str) -> None:
    """B = ∂X̂/∂v: the estimate's shift under a small drift v is B v (first order), and the
    tails options change covariances only, never the estimates."""
    on = {"drift_consider": True, "residual_scaling": False}
    base, _ = _run(method, np.zeros(2), **on)
    v = np.array([0.01, -0.005])
    moved, _ = _run(method, v, **on)
    off, _ = _run(method, np.zeros(2))
    np.testing.assert_array_equal(base.positions_xyz, off.positions_xyz)
    extra = base.covariances - off.covariances  # = δ² B Bᵀ, PSD of rank 2
    assert (np.linalg.eigvalsh(extra) > -1e-12).all()
    shift = moved.positions_xyz - base.positions_xyz
    # the shift lies in the range of B Bᵀ with the size v predicts: |shift|² ≈ vᵀBᵀB v
    # bounded by the extra covariance: shiftᵀ (δ² B Bᵀ)⁺ shift ≤ |v|² / δ² (equality when
    # v is along B's row space, which a 2-D v always is)
    pinv = np.linalg.pinv(extra, rcond=1e-9, hermitian=True)
    ratio = np.einsum("ni,nij,nj->n", shift, pinv, shift) / (v @ v / 0.2**2)
    # rational: where the correction acts (r < 1), r itself depends on the innovation,
    # so the shift is first order in v only approximately
    np.testing.assert_allclose(ratio, 1.0, rtol=0.25 if method == "rational" else 0.1)


def test_residual_factor_grows_with_a_drift_and_is_one_without() -> None:
    clean, _ = _run("rational", np.zeros(2), residual_scaling=True)
    plain, _ = _run("rational", np.zeros(2))
    np.testing.assert_allclose(clean.covariances, plain.covariances, rtol=1e-12)  # λ = 1
    # a drift across the epipolar lines (the camera moves along x): no depth explains it
    drifted, _ = _run("rational", np.array([0.0, 1.5]), residual_scaling=True)
    drifted_plain, _ = _run("rational", np.array([0.0, 1.5]))
    lam = drifted.covariances[:, 1, 1] / drifted_plain.covariances[:, 1, 1]
    assert (lam > 2.0).all()
    np.testing.assert_array_equal(drifted.positions_xyz, drifted_plain.positions_xyz)


def _lam(method: str, drift_v: np.ndarray, drift_consider: bool) -> np.ndarray:
    """``(8,)`` the residual variance factor λ a bank applies: the trace of its reported
    covariance with ``residual_scaling`` over the trace without (misfit scaling off)."""
    kw = {"drift_consider": drift_consider, "n_img": 20}
    on, _ = _run(method, drift_v, residual_scaling=True, **kw)
    off, _ = _run(method, drift_v, **kw)
    np.testing.assert_array_equal(on.positions_xyz, off.positions_xyz)
    tr = np.trace(on.covariances, axis1=1, axis2=2) / np.trace(off.covariances, axis1=1, axis2=2)
    return np.asarray(tr)


@pytest.mark.parametrize("method", ["ekf", "rational", "idp", "ukf", "batch"])
def test_residual_factor_does_not_count_the_modelled_drift_twice(method: str) -> None:
    """With the drift consider term on, λ reads the residuals against the noise the
    reported covariance already assumes (σpx² + (δ k)²): a track drifting at 2 δ across
    the epipolar lines (within the drift prior) keeps λ = 1, where the white-noise
    normalisation (consider off) gives λ ≈ 4; a drift of 7.5 δ still gives λ > 3."""
    modelled = np.array([0.0, 0.4])  # px per image, δ = 0.2
    assert (_lam(method, modelled, drift_consider=False) > 3.0).all()
    np.testing.assert_allclose(_lam(method, modelled, drift_consider=True), 1.0, atol=1e-9)
    assert (_lam(method, np.array([0.0, 1.5]), drift_consider=True) > 3.0).all()


def test_batch_consider_and_residual_factor() -> None:
    on = {"drift_consider": True, "residual_scaling": True}
    t_on, _ = _run("batch", np.zeros(2), **on)
    t_off, _ = _run("batch", np.zeros(2))
    np.testing.assert_array_equal(t_on.positions_xyz, t_off.positions_xyz)
    d = np.linalg.eigvalsh(t_on.covariances - t_off.covariances)
    assert (d > -1e-12).all() and (d.max(axis=1) > 0).all()
    v = np.array([0.01, -0.005])
    t_v, _ = _run("batch", v, drift_consider=True)
    t_c, _ = _run("batch", np.zeros(2), drift_consider=True)
    shift = t_v.positions_xyz - t_c.positions_xyz
    pinv = np.linalg.pinv(t_c.covariances - t_off.covariances, rcond=1e-9, hermitian=True)
    ratio = np.einsum("ni,nij,nj->n", shift, pinv, shift) / (v @ v / 0.2**2)
    np.testing.assert_allclose(ratio, 1.0, rtol=0.1)


def test_white_residual_and_variance_factor() -> None:
    pose = make_pose(np.eye(3), np.zeros(3))
    X = np.array([[0.1, 0.2, 2.0], [0.0, 0.0, -1.0]])
    z = project(X[:1], K_VGA, pose)
    KR = K_VGA  # R = I
    q = white_residual_sq(
        np.vstack([z + [3.0, 4.0], z]), X, KR, np.zeros(3), None, np.zeros(3), 2.0
    )
    assert q[0] == pytest.approx(25.0 / 4.0) and q[1] == 0.0  # behind the camera: no evidence
    qp = white_residual_sq(z + [3.0, 4.0], X[:1], KR, np.zeros(3), POSE_COV, np.zeros(3), 2.0)
    assert 0 < qp[0] < q[0]  # the pose noise explains part of it
    qd = white_residual_sq(
        z + [3.0, 4.0], X[:1], KR, np.zeros(3), None, np.zeros(3), 2.0, np.array([21.0])
    )
    assert qd[0] == pytest.approx(1.0)  # drift variance 21 px² added: 25 / (4 + 21)
    np.testing.assert_allclose(
        variance_factor(np.array([0.0, 9.0, 90.0]), np.array([2, 6, 6])), [1.0, 1.0, 10.0]
    )


def test_params_reject_non_bool_switches() -> None:
    with pytest.raises(ConfigError, match="drift_consider"):
        FilterParams(drift_consider=1)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="residual_scaling"):
        FilterParams(residual_scaling="yes")  # type: ignore[arg-type]


def test_misfit_factor() -> None:
    from ratkf_cli.estimation.tails import misfit_factor

    mu = misfit_factor(np.array([0.0, 3.0, 8.0, 5.0]), np.array([0, 4, 4, 0]))
    np.testing.assert_allclose(mu, [1.0, 1.0, 8.0, 1.0])  # no misfit; below 1; 2³; no count


@pytest.mark.parametrize("method", ["rational", "idp", "batch"])
def test_misfits_scale_the_reported_covariance_only(method: str) -> None:
    """A track whose patch fits worse than its image's typical ones (mean m² = 2) reports
    μ = 8 times its covariance; the others, and every estimate, are unchanged."""
    params = FilterParams(init_depth_m=2.8, init_depth_sigma_m=1.0, tracker_drift_px=0.2)
    banks = [make_filter(method, params), make_filter(method, replace(params, misfit_scaling=True))]
    rng = np.random.default_rng(4)
    X = np.column_stack([rng.uniform(-0.5, 0.5, 4), rng.uniform(-0.3, 0.3, 4), np.full(4, 3.0)])
    ids = np.arange(4, dtype=np.uint64)
    misfit = np.array([np.sqrt(2.0), 0.5, np.nan, 1.0])
    for k in range(8):
        pose = make_pose(np.eye(3), np.array([0.05 * k, 0.0, 0.0]), POSE_COV)
        z = project(X, K_VGA, pose)
        for bank in banks:
            if k == 0:
                bank.initialize(ids, z, z, K_VGA, pose)
            else:
                bank.add_misfits(ids, misfit)
                bank.update(ids, z, K_VGA, pose)
    off, on = (bank.final_table() for bank in banks)
    np.testing.assert_array_equal(on.positions_xyz, off.positions_xyz)
    mu = np.array([8.0, 1.0, 1.0, 1.0])[:, None, None]
    np.testing.assert_allclose(on.covariances, mu * off.covariances, rtol=1e-12)


def test_misfit_weighting_down_weighs_ill_fitting_sightings_in_batch_only() -> None:
    """``misfit_weighting``: ``batch`` gives a sighting of misfit m the pixel variance
    × max(1, m²), so one sighting off by 6 px with m = 8 moves it less; the filters
    ignore it (bit-identical estimates)."""
    params = FilterParams(init_depth_m=2.8, init_depth_sigma_m=1.0, tracker_drift_px=0.2)
    weighted = replace(params, misfit_weighting=True)
    rng = np.random.default_rng(6)
    X = np.column_stack([rng.uniform(-0.5, 0.5, 4), rng.uniform(-0.3, 0.3, 4), np.full(4, 3.0)])
    ids = np.arange(4, dtype=np.uint64)
    banks = {
        (m, w): make_filter(m, weighted if w else params)
        for m in ("batch", "rational")
        for w in (False, True)
    }
    for k in range(8):
        pose = make_pose(np.eye(3), np.array([0.05 * k, 0.0, 0.0]), POSE_COV)
        z = project(X, K_VGA, pose)
        misfit = np.full(4, 0.5)
        if k == 4:
            z = z + [0.0, 6.0]  # every track jumps once, and its patch says so
            misfit[:] = 8.0
        for bank in banks.values():
            if k == 0:
                bank.initialize(ids, z, z, K_VGA, pose)
            else:
                bank.add_misfits(ids, misfit)
                bank.update(ids, z, K_VGA, pose)
    t = {key: bank.final_table() for key, bank in banks.items()}
    err = {key: np.linalg.norm(v.positions_xyz - X, axis=1) for key, v in t.items()}
    assert (err["batch", True] < 0.2 * err["batch", False]).all()
    np.testing.assert_array_equal(
        t["rational", True].positions_xyz, t["rational", False].positions_xyz
    )
