"""Hypothesis properties of the vectorised update (numpy RNGs seeded by hypothesis)."""

from __future__ import annotations

import numpy as np
from estimation_helpers import (
    generic_problem,
    make_pose,
    project,
    random_intrinsics,
    random_pose_covariance,
    reference_update,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ratkf_cli.estimation import FilterParams, make_filter
from ratkf_cli.estimation.update import batch_update

PROPS = settings(max_examples=150, deadline=None, derandomize=True)
SIGMAS = [1e-3, 0.1, 0.5, 1.0, 3.0]
seeds = st.integers(min_value=0, max_value=2**32 - 1)
params_st = st.builds(
    FilterParams,
    init_depth_m=st.floats(0.5, 20.0),
    init_depth_sigma_m=st.floats(0.1, 10.0),
    pixel_sigma_px=st.sampled_from(SIGMAS),
    gate_nis=st.sampled_from([None, 18.42, 5.0]),
    gate_min_updates=st.integers(0, 4),
)


def _assert_sym_psd(P: np.ndarray, P_prior: np.ndarray) -> None:
    np.testing.assert_array_equal(P, P.transpose(0, 2, 1))
    scale = np.abs(np.linalg.eigvalsh(P_prior)).max(axis=1)
    assert (np.linalg.eigvalsh(P).min(axis=1) >= -1e-12 * scale).all()


@PROPS
@given(
    seed=seeds,
    m=st.integers(1, 40),
    params=params_st,
    with_cov=st.booleans(),
    innovation=st.sampled_from([0.0, 2.0, 50.0, 500.0]),
    rational=st.booleans(),
)
def test_r_range_psd_and_cheirality(seed, m, params, with_cov, innovation, rational) -> None:
    """0 < r ≤ 1 on applied updates; P⁺ symmetric PSD; rational never ends behind."""
    prob = generic_problem(
        np.random.default_rng(seed), m, with_cov=with_cov, innovation_px=innovation
    )
    res = batch_update(
        prob.x,
        prob.P,
        prob.z,
        prob.K,
        prob.pose,
        params,
        rational=rational,
        n_updates=prob.n_updates,
    )
    assert np.isfinite(res.positions_xyz).all() and np.isfinite(res.covariances).all()
    a = res.applied
    assert ((res.r[a] > 0.0) & (res.r[a] <= 1.0)).all()
    assert (res.r[~a] == 0.0).all()
    assert ((res.r_dims > 0.0) & (res.r_dims <= 1.0)).all()
    if not rational:
        assert (res.r[a] == 1.0).all()
    _assert_sym_psd(res.covariances, prob.P)
    if rational:
        assert (res.depth_after[a] > 0.0).all()
        floor = np.maximum(params.min_depth_m, params.guard_depth_fraction * res.depth_before)
        assert (res.depth_after[a] >= floor[a] * (1 - 1e-9)).all()


@PROPS
@given(
    seed=seeds,
    m=st.integers(1, 30),
    params=params_st,
    with_cov=st.booleans(),
    innovation=st.sampled_from([0.0, 3.0, 80.0]),
    rational=st.booleans(),
)
def test_paper_covariance_form_is_psd_by_construction(
    seed, m, params, with_cov, innovation, rational
) -> None:
    """P⁺ = P − r G H P = (1 − r) P + r [(I − GH) P (I − GH)ᵀ + G Rz Gᵀ] for the optimal G.

    The bracket is the Joseph form (a sum of PSD terms) and 0 < r ≤ 1, so P⁺ is a convex
    combination of PSD matrices: PSD. Check the identity numerically, then PSD.
    """
    prob = generic_problem(
        np.random.default_rng(seed), m, with_cov=with_cov, innovation_px=innovation
    )
    res = batch_update(
        prob.x,
        prob.P,
        prob.z,
        prob.K,
        prob.pose,
        params,
        rational=rational,
        n_updates=prob.n_updates,
    )
    R, t = prob.pose.rotation_wc, prob.pose.center_w
    for i in np.flatnonzero(res.applied):
        q = R.T @ (prob.x[i] - t)
        n = prob.K @ q
        h = n[:2] / n[2]
        H = (prob.K[:2] - np.outer(h, prob.K[2])) @ R.T / n[2]
        S_pix = params.pixel_sigma_px**2 * np.eye(2)
        if prob.pose.covariance is not None:
            from ratkf_cli.geometry.transforms import skew

            B = np.hstack([-np.eye(3), skew(prob.x[i] - prob.pose.pivot_w)])
            S_pix = S_pix + H @ B @ prob.pose.covariance @ B.T @ H.T
        Pi = prob.P[i]
        G = Pi @ H.T @ np.linalg.inv(H @ Pi @ H.T + S_pix)
        IGH = np.eye(3) - G @ H
        joseph = IGH @ Pi @ IGH.T + G @ S_pix @ G.T
        r = res.r[i]
        expected = (1 - r) * Pi + r * joseph
        scale = np.abs(Pi).max()
        np.testing.assert_allclose(res.covariances[i], expected, rtol=0, atol=1e-9 * scale)
        assert np.linalg.eigvalsh(0.5 * (joseph + joseph.T)).min() >= -1e-12 * scale
    _assert_sym_psd(res.covariances, prob.P)


@PROPS
@given(
    seed=seeds,
    m=st.integers(1, 25),
    params=params_st,
    with_cov=st.booleans(),
    innovation=st.sampled_from([0.0, 0.5, 3.0, 80.0, 1000.0]),
    rational=st.booleans(),
)
def test_batch_equals_per_landmark_calls(seed, m, params, with_cov, innovation, rational) -> None:
    """One batch of M landmarks == M calls of the same code with one landmark, to 1e-12."""
    prob = generic_problem(
        np.random.default_rng(seed), m, with_cov=with_cov, innovation_px=innovation
    )
    res = batch_update(
        prob.x,
        prob.P,
        prob.z,
        prob.K,
        prob.pose,
        params,
        rational=rational,
        n_updates=prob.n_updates,
    )
    pscale = np.abs(prob.P).max(axis=(1, 2))
    for i in range(m):
        one = batch_update(
            prob.x[i : i + 1],
            prob.P[i : i + 1],
            prob.z[i : i + 1],
            prob.K,
            prob.pose,
            params,
            rational=rational,
            n_updates=prob.n_updates[i : i + 1],
        )
        np.testing.assert_allclose(
            one.positions_xyz[0], res.positions_xyz[i], rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(
            one.covariances[0], res.covariances[i], rtol=1e-12, atol=1e-12 * pscale[i]
        )
        for name in ("r", "nis", "depth_after", "sigma_depth"):
            np.testing.assert_allclose(
                getattr(one, name)[0], getattr(res, name)[i], rtol=1e-12, atol=1e-12, err_msg=name
            )
        np.testing.assert_allclose(one.r_dims[0], res.r_dims[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(one.innovation[0], res.innovation[i], rtol=1e-12, atol=1e-12)
        assert one.flags[0] == res.flags[i]
        assert one.applied[0] == res.applied[i] and one.diverged[0] == res.diverged[i]


@PROPS
@given(
    seed=seeds,
    m=st.integers(1, 25),
    params=params_st,
    with_cov=st.booleans(),
    innovation=st.sampled_from([0.5, 3.0, 80.0, 1000.0]),
    rational=st.booleans(),
)
def test_batch_matches_np_linalg_reference(seed, m, params, with_cov, innovation, rational) -> None:
    """The closed-form batch agrees with a textbook np.linalg implementation.

    Two correct float64 implementations differ by rounding amplified by the problem:
    ``P⁺ = P − r G H P`` cancels about ``log10 λ`` digits, ``λ = ‖H P Hᵀ‖ / σ²`` (how much
    the update shrinks P), and ``τ_i`` divides two differences (``z D − N``) that cancel.
    Measured over 10⁴ random landmarks the relative disagreement stays below
    ``1e-14 · λ`` (and 1e-11 for λ < 100), so the tolerance is ``1e-12 · max(100, λ)``
    relative to ``max |P|`` (to 1e-10 for typical landmarks). Zero innovations are left out:
    there ``τ_i`` is a ratio of two rounding errors.
    """
    prob = generic_problem(
        np.random.default_rng(seed), m, with_cov=with_cov, innovation_px=innovation
    )
    res = batch_update(
        prob.x,
        prob.P,
        prob.z,
        prob.K,
        prob.pose,
        params,
        rational=rational,
        n_updates=prob.n_updates,
    )
    ref = reference_update(
        prob.x,
        prob.P,
        prob.z,
        prob.K,
        prob.pose,
        params,
        rational=rational,
        n_updates=prob.n_updates,
    )
    R, t = prob.pose.rotation_wc, prob.pose.center_w
    for i in range(m):
        q = R.T @ (prob.x[i] - t)
        n = prob.K @ q
        H = (prob.K[:2] - np.outer(n[:2] / n[2], prob.K[2])) @ R.T / n[2]
        lam = np.linalg.eigvalsh(H @ prob.P[i] @ H.T).max() / params.pixel_sigma_px**2
        tol = 1e-12 * max(100.0, lam)
        assert res.applied[i] == ref.applied[i]
        if abs(ref.r[i] - 1.0) > 1e3 * tol:  # flags are discontinuous at r = 1
            assert res.flags[i] == ref.flags[i]
        assert abs(res.r[i] - ref.r[i]) <= tol
        np.testing.assert_allclose(res.r_dims[i], ref.r_dims[i], rtol=0, atol=tol)
        assert abs(res.nis[i] - ref.nis[i]) <= tol * max(1.0, ref.nis[i])
        xs = np.abs(prob.x[i]).max() + np.abs(ref.x[i] - prob.x[i]).max() + 1.0
        assert np.abs(res.positions_xyz[i] - ref.x[i]).max() <= tol * xs
        ps = np.abs(prob.P[i]).max()
        assert np.abs(res.covariances[i] - ref.P[i]).max() <= tol * ps


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=seeds, params=params_st, with_cov=st.booleans())
def test_bank_multi_frame_properties(seed, params, with_cov) -> None:
    """Undelayed landmarks through several frames: invariants hold at every update."""
    rng = np.random.default_rng(seed)
    K = random_intrinsics(rng)
    m = 30
    R0 = Rotation.random(random_state=rng).as_matrix()
    c0 = rng.normal(size=3)
    depth = rng.uniform(0.3, 25.0, m)
    uv = np.column_stack([rng.uniform(0, 640, m), rng.uniform(0, 480, m)])
    X = c0 + ((np.column_stack([uv, np.ones(m)]) @ np.linalg.inv(K).T) * depth[:, None]) @ R0.T
    ids = rng.permutation(m).astype(np.uint64) + np.uint64(1000)
    bank = make_filter("rational", params)
    ekf = make_filter("ekf", params)
    pose = make_pose(R0, c0)
    z = project(X, K, pose)
    for b in (bank, ekf):
        b.initialize(ids, z, z, K, pose)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    for k in range(1, 6):
        c = c0 + 0.1 * k * direction
        Rk = Rotation.from_rotvec(rng.normal(scale=0.03, size=3)).as_matrix() @ R0
        cov = random_pose_covariance(rng) if with_cov else None
        pose = make_pose(Rk, c, cov, stamp_ns=k)
        z = project(X, K, pose) + rng.normal(scale=params.pixel_sigma_px, size=(m, 2))
        for b in (bank, ekf):
            before = b.table()
            batch = b.update(ids, z, K, pose)
            after = b.table()
            assert np.isfinite(after.positions_xyz).all() and np.isfinite(after.covariances).all()
            applied = batch.r > 0
            assert ((batch.r[applied] > 0) & (batch.r[applied] <= 1)).all()
            _assert_sym_psd(after.covariances, before.covariances)
            if b is bank:
                assert (batch.depth_after[applied] > 0).all()


@PROPS
@given(
    seed=seeds,
    m=st.integers(1, 40),
    sigma=st.sampled_from(SIGMAS),
    innovation=st.sampled_from([0.5, 3.0, 80.0, 1000.0]),
)
def test_paper_rule_alone_never_crosses_the_image_plane(seed, m, sigma, innovation) -> None:
    """Without the guard margin, the paper's r already keeps the point in front.

    Along ``X + τ s`` each residual is ``(D Δ_i − τ c_i) / D(τ)``, linear over linear. With
    ``Rz = σ² I`` the first-order change ``−(I − Rz S⁻¹) Δ`` shrinks at least one ``|Δ_i|``
    (``σ² Δᵀ S⁻¹ Δ < |Δ|²``), and a coordinate whose residual starts shrinking reaches its
    root ``τ_i`` before the pole ``D(τ) = 0``: ``r ≤ τ_i`` stops in front of the camera.
    """
    prob = generic_problem(np.random.default_rng(seed), m, with_cov=False, innovation_px=innovation)
    params = FilterParams(
        pixel_sigma_px=sigma, gate_nis=None, guard_depth_fraction=0.0, min_depth_m=1e-300
    )
    res = batch_update(prob.x, prob.P, prob.z, prob.K, prob.pose, params, rational=True)
    assert not (res.flags & 2).any()  # FLAG_CHEIRALITY_GUARD never needed
    assert (res.depth_after[res.applied] > 0.0).all()
