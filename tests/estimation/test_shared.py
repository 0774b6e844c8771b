"""Results shared between the banks of one image: never stale, bit-identical, read-only."""

from __future__ import annotations

import numpy as np
import pytest
from estimation_helpers import K_VGA, make_pose
from scipy.spatial.transform import Rotation

from ratkf_cli.estimation import FilterParams, make_filter
from ratkf_cli.estimation import shared as shared_mod
from ratkf_cli.estimation.idp_coords import idp_initial_state
from ratkf_cli.estimation.noise import (
    initial_ray_noise,
    initial_ray_state,
    shared_ray_noise,
    shared_ray_state,
)
from ratkf_cli.estimation.observation import check_intrinsics, check_pose

POSE_COV = np.diag([1e-4, 2e-4, 3e-4, 1e-6, 2e-6, 3e-6])


def _scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix()
    pose = make_pose(R, rng.normal(size=3), POSE_COV.copy(), pivot_w=rng.normal(size=3))
    z = rng.uniform([0.0, 0.0], [640.0, 480.0], size=(12, 2))
    return z, K_VGA.copy(), pose


def _same(a: tuple, b: tuple) -> bool:
    return all(x.tobytes() == y.tobytes() and x.shape == y.shape for x, y in zip(a, b, strict=True))


@pytest.fixture(autouse=True)
def _fresh_pool():
    shared_mod.clear()
    yield
    shared_mod.clear()


def test_shared_state_is_bit_identical_and_read_only() -> None:
    z, K, pose = _scene()
    p = FilterParams(init_depth_m=7.0)
    R, t, cov, pivot = check_pose(pose)
    ref = initial_ray_state(z, K, R, t, cov, pivot, p)
    first = shared_ray_state(z, K, R, t, cov, pivot, p)
    again = shared_ray_state(z.copy(), K.copy(), R.copy(), t.copy(), cov.copy(), pivot.copy(), p)
    assert _same(ref, first)
    assert all(x is y for x, y in zip(first, again, strict=True))  # computed once
    assert not any(x.flags.writeable for x in first)
    assert _same(
        shared_ray_noise(z, K, R, t, cov, pivot, p), initial_ray_noise(z, K, R, t, cov, pivot, p)
    )


@pytest.mark.parametrize("mutate", ["z", "K", "R", "t", "cov", "pivot"])
def test_an_input_changed_in_place_is_a_miss(mutate: str) -> None:
    """The same array objects with other values must never give the previous result."""
    z, K, pose = _scene(1)
    p = FilterParams()
    R, t, cov, pivot = check_pose(pose)
    arrays = {"z": z, "K": K, "R": R, "t": t, "cov": cov, "pivot": pivot}
    before = shared_ray_state(z, K, R, t, cov, pivot, p)
    before_noise = shared_ray_noise(z, K, R, t, cov, pivot, p)
    arrays[mutate].flat[0] += 0.25  # in place: identity unchanged
    after = shared_ray_state(z, K, R, t, cov, pivot, p)
    after_noise = shared_ray_noise(z, K, R, t, cov, pivot, p)
    assert _same(after, initial_ray_state(z, K, R, t, cov, pivot, p))
    assert _same(after_noise, initial_ray_noise(z, K, R, t, cov, pivot, p))
    assert not _same(after, before)
    assert not _same(after_noise, before_noise)


def test_params_that_differ_are_not_shared() -> None:
    z, K, pose = _scene(2)
    R, t, cov, pivot = check_pose(pose)
    for p in (
        FilterParams(init_depth_m=3.0),
        FilterParams(init_depth_m=4.0),
        FilterParams(init_depth_m=4.0, pixel_sigma_px=2.0),
        FilterParams(init_depth_m=4.0, pixel_sigma_px=2.0, init_depth_sigma_m=0.5),
    ):
        got = shared_ray_state(z, K, R, t, cov, pivot, p)
        assert _same(got, initial_ray_state(z, K, R, t, cov, pivot, p))
    for p in (FilterParams(), FilterParams(init_inverse_depth_sigma=0.01)):
        got = idp_initial_state(z, K, R, t, cov, pivot, p)
        shared_mod.clear()
        assert _same(got, idp_initial_state(z, K, R, t, cov, pivot, p))


@pytest.mark.parametrize("methods", [("rational", "ekf", "ukf"), ("idp", "idp-rational")])
def test_banks_of_one_image_get_what_each_would_compute_alone(methods: tuple[str, ...]) -> None:
    z, K, pose = _scene(3)
    ids = np.arange(z.shape[0], dtype=np.uint64)
    params = [FilterParams(), FilterParams(), FilterParams(init_depth_m=5.0)]
    tables = []
    for method, p in zip(methods, params, strict=False):
        bank = make_filter(method, p)
        bank.initialize(ids, z, z, K, pose)
        tables.append(bank.table())
    for method, p, table in zip(methods, params, tables, strict=False):
        shared_mod.clear()
        alone = make_filter(method, p)
        alone.initialize(ids, z, z, K, pose)
        ref = alone.table()
        assert ref.positions_xyz.tobytes() == table.positions_xyz.tobytes()
        assert ref.covariances.tobytes() == table.covariances.tobytes()
    # the pose moved in place between two images: the second image is not the first
    bank_a, bank_b = (
        make_filter(methods[0], FilterParams()),
        make_filter(methods[1], FilterParams()),
    )
    bank_a.initialize(ids, z, z, K, pose)
    pose.center_w[0] += 1.0
    bank_b.initialize(ids, z, z, K, pose)
    shared_mod.clear()
    ref = make_filter(methods[1], FilterParams())
    ref.initialize(ids, z, z, K, pose)
    assert ref.table().positions_xyz.tobytes() == bank_b.table().positions_xyz.tobytes()
    assert bank_a.table().positions_xyz.tobytes() != bank_b.table().positions_xyz.tobytes()


def test_a_validated_pose_made_non_finite_in_place_is_rejected() -> None:
    _, K, pose = _scene(4)
    check_pose(pose)
    check_intrinsics(K)
    pose.rotation_wc[1, 1] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        check_pose(pose)
    pose.rotation_wc[1, 1] = 0.5
    check_pose(pose)  # finite, even if not a rotation: only finiteness is checked
    pose.covariance[2, 3] = np.inf
    with pytest.raises(ValueError, match="covariance"):
        check_pose(pose)
    K[0, 2] = np.inf
    with pytest.raises(ValueError, match="finite"):
        check_intrinsics(K)


@pytest.mark.parametrize("method", ["rational", "idp"])
def test_pixels_made_non_finite_in_place_are_rejected(method: str) -> None:
    """A pixel array changed in place between two calls is checked again."""
    z, K, pose = _scene(5)
    ids = np.arange(z.shape[0], dtype=np.uint64)
    bank = make_filter(method, FilterParams())
    bank.initialize(ids, z, z, K, pose)
    bank.update(ids, z, K, pose)
    z[3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        bank.update(ids, z, K, pose)
    with pytest.raises(ValueError, match="non-finite"):
        make_filter(method, FilterParams()).initialize(ids, z, z, K, pose)


def test_large_pixel_arrays_are_still_checked() -> None:
    rng = np.random.default_rng(6)
    z = rng.uniform(0.0, 480.0, size=(3000, 2))
    ids = np.arange(3000, dtype=np.uint64)
    bank = make_filter("ekf", FilterParams())
    bank.initialize(ids, z, z, K_VGA, make_pose(np.eye(3), np.zeros(3)))
    z[2999, 0] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        bank.update(ids, z, K_VGA, make_pose(np.eye(3), np.zeros(3)))
