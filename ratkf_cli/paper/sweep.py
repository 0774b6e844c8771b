"""The innovation sweep of the paper's Fig. 6: one update for innovations of 1 to 100 px.

A first camera (identity pose, :data:`~ratkf_cli.paper.montecarlo.K_SIM`) creates a point on
the viewing ray of a pixel at depth 10 m (σ = 5 m along the ray, 1 px across). A second
camera, 1 m to the right, observes a pixel on the projection of that ray (the epipolar
line), ``Δ`` pixels from the prediction towards nearer depths; the true point is the
triangulation of that pixel with the first ray. Each ``Δ`` gets one update from the same
prior, plain (``ekf``) and corrected (``rational``), through the library's own
:func:`~ratkf_cli.estimation.update.batch_update`; the figure shows the distance of each
update to its true point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation import FilterParams
from ratkf_cli.estimation.noise import initial_ray_state
from ratkf_cli.estimation.update import batch_update
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.paper.montecarlo import K_SIM

__all__ = ["Sweep", "innovation_sweep"]

PIXEL = np.array([[400.0, 260.0]])
BASELINE = np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True, slots=True, eq=False)
class Sweep:
    """Numbers behind Fig. 6."""

    innovations_px: NDArray[np.float64]  # (n,)
    prior_x: NDArray[np.float64]  # (3,)
    true_points: NDArray[np.float64]  # (n, 3)
    ekf_points: NDArray[np.float64]  # (n, 3)
    rational_points: NDArray[np.float64]  # (n, 3)
    ekf_distance: NDArray[np.float64]  # (n,)
    rational_distance: NDArray[np.float64]  # (n,)
    r: NDArray[np.float64]  # (n,)
    observations_px: NDArray[np.float64]  # (n, 2)
    second_center: NDArray[np.float64]  # (3,)


def innovation_sweep(innovations_px: NDArray[np.float64] | None = None) -> Sweep:
    """Run the sweep (deterministic); default innovations 1, 2, …, 100 px."""
    deltas = np.arange(1.0, 101.0) if innovations_px is None else np.asarray(innovations_px)
    n = deltas.shape[0]
    params = FilterParams(
        init_depth_m=10.0, init_depth_sigma_m=5.0, pixel_sigma_px=1.0, gate_nis=None
    )
    I3 = np.eye(3)
    x0, P0, ray = initial_ray_state(PIXEL, K_SIM, I3, np.zeros(3), None, np.zeros(3), params)
    pose2 = CameraPose(
        stamp_ns=1,
        rotation_wc=I3,
        center_w=BASELINE.copy(),
        covariance=None,
        pivot_w=BASELINE.copy(),
    )

    # the epipolar line: projections in camera 2 of the first ray, direction to nearer depths
    def h2(X: NDArray[np.float64]) -> NDArray[np.float64]:
        uvw = (X - BASELINE) @ K_SIM.T
        return uvw[:, :2] / uvw[:, 2:3]

    h_prior = h2(x0)[0]
    near = h2(0.5 * x0)[0] - h_prior
    e = near / np.linalg.norm(near)
    z = h_prior[None, :] + deltas[:, None] * e[None, :]
    # triangulation with the first ray: (z_u K3 − K1)·(d ray − b) = 0, linear in d
    a = z[:, :1] * K_SIM[2][None, :] - K_SIM[0][None, :]
    d = (a @ BASELINE) / (a @ ray[0])
    truth = d[:, None] * ray[0][None, :]
    xs = np.repeat(x0, n, axis=0)
    Ps = np.repeat(P0, n, axis=0)
    ekf = batch_update(xs, Ps, z, K_SIM, pose2, params, rational=False)
    rat = batch_update(xs, Ps, z, K_SIM, pose2, params, rational=True)
    return Sweep(
        innovations_px=deltas,
        prior_x=x0[0],
        true_points=truth,
        ekf_points=ekf.positions_xyz,
        rational_points=rat.positions_xyz,
        ekf_distance=np.linalg.norm(ekf.positions_xyz - truth, axis=1),
        rational_distance=np.linalg.norm(rat.positions_xyz - truth, axis=1),
        r=rat.r,
        observations_px=z,
        second_center=BASELINE.copy(),
    )
