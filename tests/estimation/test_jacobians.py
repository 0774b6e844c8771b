"""Finite-difference checks of the Jacobians and the EKF against filterpy."""

from __future__ import annotations

import numpy as np
import pytest
from estimation_helpers import (
    generic_problem,
    make_pose,
    project,
    random_intrinsics,
    random_pose_covariance,
)
from filterpy.kalman import ExtendedKalmanFilter
from scipy.spatial.transform import Rotation

from ratkf_cli.estimation import FilterParams
from ratkf_cli.estimation.observation import observation_model, pose_jacobian
from ratkf_cli.estimation.update import batch_update
from ratkf_cli.geometry.transforms import skew


def _scene(seed: int, m: int = 20):
    rng = np.random.default_rng(seed)
    K = random_intrinsics(rng)
    R = Rotation.random(random_state=rng).as_matrix()
    c = rng.normal(size=3)
    depth = rng.uniform(0.5, 20.0, m)
    uv = np.column_stack([rng.uniform(0, 640, m), rng.uniform(0, 480, m)])
    X = c + ((np.column_stack([uv, np.ones(m)]) @ np.linalg.inv(K).T) * depth[:, None]) @ R.T
    pivot = c + rng.normal(scale=0.7, size=3)
    return rng, K, make_pose(R, c, pivot_w=pivot), X


@pytest.mark.parametrize("seed", range(5))
def test_observation_jacobian_matches_central_differences(seed: int) -> None:
    _, K, pose, X = _scene(seed)
    h, H = observation_model(X, K, pose)
    np.testing.assert_allclose(h, project(X, K, pose), rtol=1e-12)
    eps = 1e-6
    H_fd = np.empty_like(H)
    for j in range(3):
        dX = np.zeros(3)
        dX[j] = eps
        H_fd[:, :, j] = (project(X + dX, K, pose) - project(X - dX, K, pose)) / (2 * eps)
    np.testing.assert_allclose(H, H_fd, rtol=1e-6, atol=1e-6 * np.abs(H).max())


def _perturbed(pose, delta: np.ndarray):
    """The pose perturbation of CameraPose: δt then a left rotation δθ about the pivot."""
    dR = Rotation.from_rotvec(delta[3:]).as_matrix()
    R = dR @ pose.rotation_wc
    t = pose.pivot_w + dR @ (pose.center_w - pose.pivot_w) + delta[:3]
    return make_pose(R, t, pivot_w=pose.pivot_w)


@pytest.mark.parametrize("seed", range(5))
def test_pose_jacobian_matches_central_differences(seed: int) -> None:
    """∂h/∂(δt, δθ) = H B, B = [−I, skew(X − pivot)]: the sign is checked numerically."""
    _, K, pose, X = _scene(seed)
    _, H = observation_model(X, K, pose)
    J = pose_jacobian(H, X, pose.pivot_w)
    eps = 1e-6
    J_fd = np.empty_like(J)
    for j in range(6):
        d = np.zeros(6)
        d[j] = eps
        J_fd[:, :, j] = (
            project(X, K, _perturbed(pose, d)) - project(X, K, _perturbed(pose, -d))
        ) / (2 * eps)
    np.testing.assert_allclose(J, J_fd, rtol=1e-5, atol=1e-6 * np.abs(J).max())
    # The opposite sign of the rotation block is clearly wrong (the test can fail).
    J_wrong = J.copy()
    J_wrong[:, :, 3:] *= -1
    assert not np.allclose(J_wrong, J_fd, rtol=1e-3, atol=1e-3 * np.abs(J).max())


def test_pose_covariance_enters_S_as_H_B_Sigma_Bt_Ht() -> None:
    """Monte-Carlo-free check: the NIS of the core uses Rz = σ²I + J Σ Jᵀ with the FD J."""
    rng, K, pose0, X = _scene(11, m=8)
    cov = random_pose_covariance(rng)
    pose = make_pose(pose0.rotation_wc, pose0.center_w, cov, pivot_w=pose0.pivot_w)
    P = np.tile(np.diag([0.04, 0.09, 0.25]), (8, 1, 1))
    z = project(X, K, pose) + rng.normal(scale=3.0, size=(8, 2))
    params = FilterParams(pixel_sigma_px=0.7, gate_nis=None)
    res = batch_update(X, P, z, K, pose, params, rational=False)
    h, H = observation_model(X, K, pose)
    for i in range(8):
        eps = 1e-6
        J = np.empty((2, 6))
        for j in range(6):
            d = np.zeros(6)
            d[j] = eps
            J[:, j] = (
                project(X[i : i + 1], K, _perturbed(pose, d))
                - project(X[i : i + 1], K, _perturbed(pose, -d))
            )[0] / (2 * eps)
        S = H[i] @ P[i] @ H[i].T + 0.49 * np.eye(2) + J @ cov @ J.T
        d_ = z[i] - h[i]
        assert res.nis[i] == pytest.approx(d_ @ np.linalg.solve(S, d_), rel=1e-6)
        B = np.hstack([-np.eye(3), skew(X[i] - pose.pivot_w)])
        np.testing.assert_allclose(H[i] @ B, J, rtol=1e-5, atol=1e-6 * np.abs(J).max())


@pytest.mark.parametrize("with_cov", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_ekf_matches_filterpy(seed: int, with_cov: bool) -> None:
    """method ekf == filterpy.kalman.ExtendedKalmanFilter.update on the same inputs."""
    prob = generic_problem(
        np.random.default_rng(100 + seed), 15, with_cov=with_cov, innovation_px=20.0
    )
    params = FilterParams(pixel_sigma_px=0.8, gate_nis=None)
    res = batch_update(prob.x, prob.P, prob.z, prob.K, prob.pose, params, rational=False)

    def hx(x: np.ndarray) -> np.ndarray:
        return project(x.reshape(1, 3), prob.K, prob.pose).reshape(2, 1)

    def jac(x: np.ndarray) -> np.ndarray:
        return observation_model(x.reshape(1, 3), prob.K, prob.pose)[1][0]

    for i in range(15):
        assert res.applied[i]
        ekf = ExtendedKalmanFilter(dim_x=3, dim_z=2)
        ekf.x = prob.x[i].reshape(3, 1).copy()
        ekf.P = prob.P[i].copy()
        Rz = params.pixel_sigma_px**2 * np.eye(2)
        if with_cov:
            B = np.hstack([-np.eye(3), skew(prob.x[i] - prob.pose.pivot_w)])
            Hi = jac(prob.x[i])
            Rz = Rz + Hi @ B @ prob.pose.covariance @ B.T @ Hi.T
        ekf.update(prob.z[i].reshape(2, 1), jac, hx, R=Rz)
        scale = np.abs(prob.P[i]).max()
        np.testing.assert_allclose(
            res.positions_xyz[i],
            ekf.x.ravel(),
            rtol=1e-9,
            atol=1e-9 * (np.abs(prob.x[i]).max() + 1),
        )
        np.testing.assert_allclose(res.covariances[i], ekf.P, rtol=0, atol=1e-9 * scale)
