"""``ukf`` and ``ekf`` against filterpy's reference filters, on the same inputs, to 1e-9.

filterpy is a test dependency only. Its UKF runs ``predict`` (identity motion, no process
noise: the sigma points of the prior) then ``update`` with the same Merwe sigma-point
parameters; its EKF runs ``update`` with the pinhole Jacobian.
"""

from __future__ import annotations

import numpy as np
import pytest
from estimation_helpers import make_pose, random_intrinsics
from stack_wrappers import ukf_batch_update

from ratkf_cli.estimation import FilterParams
from ratkf_cli.estimation.observation import observation_model
from ratkf_cli.estimation.update import batch_update

filterpy_kalman = pytest.importorskip("filterpy.kalman")


def _case(seed: int) -> tuple[np.ndarray, ...]:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    K = random_intrinsics(rng)
    R = Rotation.from_rotvec(rng.normal(scale=0.2, size=3)).as_matrix()
    t = rng.normal(scale=0.5, size=3)
    X = t + R @ np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(4, 9)])
    A = rng.normal(size=(3, 3)) * rng.uniform(0.05, 0.4)
    P = A @ A.T + 1e-3 * np.eye(3)
    h, _ = observation_model(X[None], K, make_pose(R, t))
    z = h[0] + rng.normal(scale=3.0, size=2)
    return K, R, t, X, P, z


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize(("alpha", "beta", "kappa"), [(1.0, 2.0, 0.0), (0.5, 2.0, 1.0)])
def test_ukf_matches_filterpy_unscented_kalman_filter(
    seed: int, alpha: float, beta: float, kappa: float
) -> None:
    K, R, t, X, P, z = _case(seed)
    pose = make_pose(R, t)
    Rz = np.array([[2.0, 0.3], [0.3, 1.5]])

    def hx(x: np.ndarray) -> np.ndarray:
        return observation_model(np.asarray(x)[None], K, pose)[0][0]

    points = filterpy_kalman.MerweScaledSigmaPoints(3, alpha=alpha, beta=beta, kappa=kappa)
    ref = filterpy_kalman.UnscentedKalmanFilter(
        dim_x=3, dim_z=2, dt=1.0, hx=hx, fx=lambda x, dt: x, points=points
    )
    ref.x = X.copy()
    ref.P = P.copy()
    ref.Q = np.zeros((3, 3))
    ref.R = Rz
    ref.predict()
    ref.update(z)

    params = FilterParams(ukf_alpha=alpha, ukf_beta=beta, ukf_kappa=kappa, gate_nis=None)
    res = ukf_batch_update(X[None], P[None], z[None], K, pose, params, obs_cov=Rz[None])
    assert res.applied[0] and not res.flags[0]  # no sigma point behind the camera
    scale_x = np.abs(X).max()
    np.testing.assert_allclose(res.positions_xyz[0], ref.x, rtol=0, atol=1e-9 * scale_x)
    np.testing.assert_allclose(res.covariances[0], ref.P, rtol=0, atol=1e-9 * np.abs(P).max())
    np.testing.assert_allclose(res.innovation[0], ref.y, rtol=0, atol=1e-9 * np.abs(z).max())


@pytest.mark.parametrize("seed", range(8))
def test_ekf_matches_filterpy_extended_kalman_filter(seed: int) -> None:
    K, R, t, X, P, z = _case(seed)
    pose = make_pose(R, t)
    sigma = 1.7

    def Hj(x: np.ndarray) -> np.ndarray:
        return observation_model(np.asarray(x).reshape(1, 3), K, pose)[1][0]

    def Hx(x: np.ndarray) -> np.ndarray:
        return observation_model(np.asarray(x).reshape(1, 3), K, pose)[0][0].reshape(2, 1)

    ref = filterpy_kalman.ExtendedKalmanFilter(dim_x=3, dim_z=2)
    ref.x = X.reshape(3, 1).copy()
    ref.P = P.copy()
    ref.update(z.reshape(2, 1), Hj, Hx, R=sigma**2 * np.eye(2))

    params = FilterParams(pixel_sigma_px=sigma, gate_nis=None)
    res = batch_update(X[None], P[None], z[None], K, pose, params, rational=False)
    np.testing.assert_allclose(
        res.positions_xyz[0], ref.x[:, 0], rtol=0, atol=1e-9 * np.abs(X).max()
    )
    np.testing.assert_allclose(res.covariances[0], ref.P, rtol=0, atol=1e-9 * np.abs(P).max())
