"""The component-row ``ukf`` kernel against the former ``(M, 7, 3)`` implementation."""

from __future__ import annotations

import numpy as np
import pytest
from estimation_helpers import generic_problem, make_pose, project
from hypothesis import given, settings
from hypothesis import strategies as st
from stack_wrappers import ukf_batch_update
from ukf_reference import _ukf_update, reference_ukf_update

from ratkf_cli.estimation import FilterParams, make_filter
from ratkf_cli.estimation.noise import pixel_variance
from ratkf_cli.estimation.observation import check_pose, observation_model, pose_jacobian
from ratkf_cli.estimation.ukf import UkfFilterBank, merwe_weights

pytestmark = pytest.mark.skipif(
    np.finfo(np.longdouble).eps > 1e-17, reason="needs an extended-precision long double"
)
PROPS = settings(max_examples=150, deadline=None, derandomize=True)
seeds = st.integers(min_value=0, max_value=2**32 - 1)
params_st = st.builds(
    FilterParams,
    pixel_sigma_px=st.sampled_from([1e-3, 0.5, 1.0, 3.0]),
    gate_nis=st.sampled_from([None, 18.42, 5.0]),
    gate_min_updates=st.integers(0, 4),
    ukf_alpha=st.sampled_from([1.0, 0.5, 1e-2]),
    ukf_kappa=st.sampled_from([0.0, 1.0]),
    guard_depth_fraction=st.sampled_from([0.1, 0.5]),
)


def _problem(seed: int, m: int, with_cov: bool, innovation: float, behind: bool):
    rng = np.random.default_rng(seed)
    prob = generic_problem(rng, m, with_cov=with_cov, innovation_px=innovation)
    x = prob.x.copy()
    if behind:  # some landmarks behind the camera, one at its centre
        flip = rng.random(m) < 0.2
        x[flip] = 2.0 * prob.pose.center_w - x[flip]
        x[0] = prob.pose.center_w
    anchor_c = x - rng.normal(scale=2.0, size=(m, 3))
    anchor_a = rng.normal(size=(m, 3))
    anchor_a /= np.linalg.norm(anchor_a, axis=1)[:, None]
    var = rng.uniform(0.5, 4.0, m)
    return prob, x, anchor_c, anchor_a, var


def _exact(x, P, z, K, pose, params, **kw):
    """The reference evaluated in extended precision."""
    R, t, cov, pivot = check_pose(pose)
    e = np.longdouble
    kw = {
        k: (v.astype(e) if isinstance(v, np.ndarray) and v.dtype.kind == "f" else v)
        for k, v in kw.items()
    }
    with np.errstate(all="ignore"):
        return _ukf_update(
            x.astype(e),
            P.astype(e),
            z.astype(e),
            K.astype(e),
            R.astype(e),
            t.astype(e),
            None if cov is None else cov.astype(e),
            pivot.astype(e),
            params,
            kw.get("n_updates"),
            kw.get("anchor_center_w"),
            kw.get("anchor_axis_w"),
            kw.get("pixel_var_px2"),
            kw.get("obs_cov"),
        )


def _amplification(x, P, K, pose, params, var) -> np.ndarray:
    """How much each landmark's update amplifies rounding: cond(S) · max(1, |Wm₀|) / c.

    ``S`` is taken at the linearisation (``H P Hᵀ + Rz``), ``c`` is the cheirality shrink
    of the spread (the projected deviations are scaled by 1/c) and ``|Wm₀|`` the largest
    sigma-point weight (cancellation in ``ȳ``).
    """
    R, t = pose.rotation_wc, pose.center_w
    depth = (x - t) @ R[:, 2]
    good = depth > params.min_depth_m
    amp = np.ones(x.shape[0])
    _, Wm, _ = merwe_weights(3, params.ukf_alpha, params.ukf_beta, params.ukf_kappa)
    c = 3.0 + params.ukf_alpha**2 * (3.0 + params.ukf_kappa) - 3.0
    for i in np.flatnonzero(good):
        L = np.linalg.cholesky(c * P[i])
        reach = np.abs(L.T @ R[:, 2]).max()
        room = depth[i] - max(params.min_depth_m, params.guard_depth_fraction * depth[i])
        shrink = min(1.0, room / reach) if reach > room else 1.0
        h, H = observation_model(x[i : i + 1], K, pose)
        Rz = (params.pixel_sigma_px**2 if var is None else var[i]) * np.eye(2)
        if pose.covariance is not None:
            J = pose_jacobian(H, x[i : i + 1], pose.pivot_w)[0]
            Rz = Rz + J @ pose.covariance @ J.T
        S = H[0] @ P[i] @ H[0].T + Rz
        amp[i] = np.linalg.cond(S) * max(1.0, abs(Wm[0])) / max(shrink, 1e-12)
    return amp


def _assert_same(res, ref, exact, P_prior, amp) -> None:
    """Same decisions as the reference; values as close to the exact ones as its own.

    Ill-conditioned ``S``, sharply guarded updates and extreme weights amplify rounding
    (:func:`_amplification`); both implementations then differ from the
    extended-precision result by far more than 1e-16 relative. So the new values are
    compared with the exact ones: at most 10× the reference's own error, plus
    ``1e-14 · amplification`` relative.
    """
    np.testing.assert_array_equal(res.applied, ref.applied)
    np.testing.assert_array_equal(res.diverged, ref.diverged)
    np.testing.assert_array_equal(res.flags, ref.flags)
    np.testing.assert_array_equal(res.r, ref.r)
    np.testing.assert_array_equal(res.r_dims, ref.r_dims)
    np.testing.assert_array_equal(res.covariances, res.covariances.transpose(0, 2, 1))
    m = res.r.shape[0]
    rel = 1e-14 * amp + 1e-13
    xs = np.abs(ref.positions_xyz).max(axis=1) + 1.0
    ps = np.abs(P_prior).max(axis=(1, 2))
    for name, scale in (
        ("positions_xyz", xs),
        ("covariances", ps),
        ("nis", 1.0 + ref.nis),
        ("depth_before", xs),
        ("depth_after", xs),
        ("sigma_depth", np.sqrt(ps)),
        ("innovation", 1.0 + np.abs(ref.innovation).max(axis=1)),
    ):
        a, b = getattr(res, name).reshape(m, -1), getattr(ref, name).reshape(m, -1)
        ex = np.asarray(getattr(exact, name), dtype=np.longdouble).reshape(m, -1)
        err_new = np.abs(a - ex).max(axis=1)
        err_ref = np.abs(b - ex).max(axis=1)
        ok = err_new <= 10.0 * err_ref + rel * scale
        assert ok.all(), (name, err_new[~ok], err_ref[~ok], scale[~ok])


@PROPS
@given(
    seed=seeds,
    m=st.integers(1, 40),
    params=params_st,
    with_cov=st.booleans(),
    innovation=st.sampled_from([0.0, 2.0, 50.0]),
    behind=st.booleans(),
    drift=st.booleans(),
    anchor=st.booleans(),
)
def test_components_match_the_stack_implementation(
    seed, m, params, with_cov, innovation, behind, drift, anchor
) -> None:
    prob, x, anchor_c, anchor_a, var = _problem(seed, m, with_cov, innovation, behind)
    kw = dict(
        n_updates=prob.n_updates,
        anchor_center_w=anchor_c if anchor else None,
        anchor_axis_w=anchor_a if anchor else None,
        pixel_var_px2=var if drift else None,
    )
    res = ukf_batch_update(x, prob.P, prob.z, prob.K, prob.pose, params, **kw)
    ref = reference_ukf_update(x, prob.P, prob.z, prob.K, prob.pose, params, **kw)
    exact = _exact(x, prob.P, prob.z, prob.K, prob.pose, params, **kw)
    amp = _amplification(x, prob.P, prob.K, prob.pose, params, var if drift else None)
    _assert_same(res, ref, exact, prob.P, amp)
    assert np.isfinite(res.positions_xyz).all() and np.isfinite(res.covariances).all()
    # one batch == one call per landmark
    for i in range(m):
        one = ukf_batch_update(
            x[i : i + 1],
            prob.P[i : i + 1],
            prob.z[i : i + 1],
            prob.K,
            prob.pose,
            params,
            n_updates=prob.n_updates[i : i + 1],
            anchor_center_w=anchor_c[i : i + 1] if anchor else None,
            anchor_axis_w=anchor_a[i : i + 1] if anchor else None,
            pixel_var_px2=var[i : i + 1] if drift else None,
        )
        assert one.flags[0] == res.flags[i] and one.applied[0] == res.applied[i]
        assert one.diverged[0] == res.diverged[i]
        np.testing.assert_allclose(
            one.positions_xyz[0], res.positions_xyz[i], rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(
            one.covariances[0], res.covariances[i], rtol=1e-12, atol=1e-12 * np.abs(prob.P[i]).max()
        )


@PROPS
@given(seed=seeds, m=st.integers(1, 20))
def test_obs_cov_matches_the_stack_implementation(seed, m) -> None:
    prob, x, _, _, _ = _problem(seed, m, True, 3.0, False)
    rng = np.random.default_rng(seed + 1)
    A = rng.normal(size=(m, 2, 2))
    Rz = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(2)
    params = FilterParams(gate_nis=None)
    res = ukf_batch_update(x, prob.P, prob.z, prob.K, prob.pose, params, obs_cov=Rz)
    ref = reference_ukf_update(x, prob.P, prob.z, prob.K, prob.pose, params, obs_cov=Rz)
    exact = _exact(x, prob.P, prob.z, prob.K, prob.pose, params, obs_cov=Rz)
    _assert_same(res, ref, exact, prob.P, np.full(m, 1e8))


class _StackPathBank(UkfFilterBank):
    """The same bank, updated through the stack wrapper (``ukf_batch_update``, ``_set_P``)."""

    def _step_store(self, rows, z, K, pose, sightings=None, n_updates=None):  # type: ignore[no-untyped-def]
        res = ukf_batch_update(
            self._x.take(rows, axis=0),
            self._get_P(rows),
            z,
            K,
            pose,
            self.params,
            n_updates=self._updates.take(rows),
            anchor_center_w=self._anchor_center.take(rows, axis=0),
            anchor_axis_w=self._anchor_axis.take(rows, axis=0),
            pixel_var_px2=pixel_variance(self.params, self._sightings.take(rows) - 1),
        )
        self._x[rows] = res.positions_xyz
        self._set_P(rows, res.covariances)
        return res


@settings(max_examples=30, deadline=None, derandomize=True)
@given(seed=seeds, with_cov=st.booleans(), drift=st.sampled_from([0.0, 0.2]))
def test_bank_component_path_equals_the_stack_path(seed, with_cov, drift) -> None:
    rng = np.random.default_rng(seed)
    K = np.array([[400.0, 0.0, 320.0], [0.0, 410.0, 240.0], [0.0, 0.0, 1.0]])
    pts = rng.uniform([-3, -2, 3], [3, 2, 12], (60, 3))
    params = FilterParams(tracker_drift_px=drift, init_depth_m=4.0, init_depth_sigma_m=2.0)
    fast = make_filter("ukf", params)
    slow = _StackPathBank("ukf", params)
    assert type(fast) is UkfFilterBank
    ids = np.arange(60, dtype=np.uint64)
    for k in range(8):
        cov = np.diag([1e-4] * 3 + [1e-6] * 3) if with_cov else None
        pose = make_pose(np.eye(3), [0.15 * k, 0.02 * k, 0.1 * k], cov, stamp_ns=k)
        z = project(pts, K, pose) + rng.normal(scale=0.5, size=(60, 2))
        if k == 0:
            for b in (fast, slow):
                b.initialize(ids, z, z, K, pose)
            continue
        sel = np.sort(rng.choice(60, 45, replace=False))
        a = fast.update(ids[sel], z[sel], K, pose)
        b = slow.update(ids[sel], z[sel], K, pose)
        np.testing.assert_array_equal(a.flags, b.flags)
        np.testing.assert_allclose(a.nis, b.nis, rtol=1e-10, atol=1e-12)
        ta, tb = fast.table(), slow.table()
        np.testing.assert_array_equal(ta.status, tb.status)
        np.testing.assert_allclose(ta.positions_xyz, tb.positions_xyz, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ta.covariances, tb.covariances, rtol=1e-10, atol=1e-15)
