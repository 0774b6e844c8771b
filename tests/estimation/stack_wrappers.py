"""The ``ukf`` and ``idp`` kernels on ``(M, 3)`` / ``(M, 3, 3)`` stacks (tests only).

The library's kernels take a :class:`~ratkf_cli.estimation.kernel.LandmarkBlock` of
component rows (what a bank gathers); these wrappers build one from stacks, run the
kernel with the library's chunk driver and return a
:class:`~ratkf_cli.estimation.kernel.StepResult`, so the tests can call a kernel row by
row and in a batch (the Cartesian one is the library's own
:func:`~ratkf_cli.estimation.update.batch_update`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.idp import IdpKernel
from ratkf_cli.estimation.kernel import (
    Camera,
    LandmarkBlock,
    StepResult,
    run_kernel,
)
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.ukf import UkfKernel
from ratkf_cli.geometry.pose import CameraPose

__all__ = ["idp_batch_update", "ukf_batch_update"]


def ukf_batch_update(
    positions_xyz: NDArray[np.float64],
    covariances: NDArray[np.float64],
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    pose: CameraPose,
    params: FilterParams,
    *,
    n_updates: NDArray[np.integer] | None = None,
    anchor_center_w: NDArray[np.float64] | None = None,
    anchor_axis_w: NDArray[np.float64] | None = None,
    pixel_var_px2: NDArray[np.float64] | None = None,
    obs_cov: NDArray[np.float64] | None = None,
) -> StepResult:
    """Unscented update of ``M`` Cartesian landmarks: the arguments of ``batch_update``;
    ``obs_cov`` ``(M, 2, 2)`` px², when given, replaces ``Rz`` (upper triangle used)."""
    block = LandmarkBlock.of_stacks(
        positions_xyz,
        covariances,
        z_px,
        n_updates=n_updates,
        pixel_var_px2=pixel_var_px2,
        anchor_axis_w=anchor_axis_w,
        anchor_center_w=anchor_center_w,
        obs_cov=obs_cov,
    )
    return run_kernel(UkfKernel(), block, Camera.of(K, pose), params).step_result()


def idp_batch_update(
    y: NDArray[np.float64],
    Py: NDArray[np.float64],
    R0: NDArray[np.float64],
    c0: NDArray[np.float64],
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    pose: CameraPose,
    params: FilterParams,
    *,
    rational: bool,
    n_updates: NDArray[np.integer] | None = None,
    pixel_var_px2: NDArray[np.float64] | None = None,
) -> StepResult:
    """Update ``M`` inverse-depth landmarks ``y`` ``(M, 3)`` (covariance ``Py``, anchors
    ``R0`` ``(M, 3, 3)`` and ``c0`` ``(M, 3)``); the result's state is ``y``."""
    block = LandmarkBlock.of_stacks(
        y,
        np.reshape(Py, (-1, 3, 3)),
        z_px,
        n_updates=n_updates,
        pixel_var_px2=pixel_var_px2,
        anchor_center_w=c0,
        anchor_rotation_w=R0,
    )
    kernel = IdpKernel(rational=rational)
    return run_kernel(kernel, block, Camera.of(K, pose), params).step_result()
