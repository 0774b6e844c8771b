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
    component_rows,
    run_kernel,
    upper_rows,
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
    x = np.asarray(positions_xyz, dtype=np.float64)
    P = np.asarray(covariances, dtype=np.float64)
    z = np.asarray(z_px, dtype=np.float64)
    M = x.shape[0]
    if x.shape != (M, 3) or P.shape != (M, 3, 3) or z.shape != (M, 2):
        raise ValueError(
            f"expected (M, 3), (M, 3, 3), (M, 2) arrays, got {x.shape!r}, {P.shape!r}, {z.shape!r}"
        )
    obs_c = None
    if obs_cov is not None:
        obs_c = np.ascontiguousarray(
            np.asarray(obs_cov, dtype=np.float64).reshape(M, 4)[:, [0, 1, 3]].T
        )
    block = LandmarkBlock(
        state=np.ascontiguousarray(x.T),
        cov=upper_rows(P),
        z=np.ascontiguousarray(z.T),
        n_updates=None if n_updates is None else np.asarray(n_updates),
        pixel_var=None if pixel_var_px2 is None else np.asarray(pixel_var_px2, np.float64),
        anchor_axis=component_rows(anchor_axis_w),
        anchor_center=component_rows(anchor_center_w),
        obs_cov=obs_c,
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
    y_a = np.asarray(y, dtype=np.float64)
    M = y_a.shape[0]
    block = LandmarkBlock(
        state=np.ascontiguousarray(y_a.T),
        cov=upper_rows(np.asarray(Py, dtype=np.float64).reshape(M, 3, 3)),
        z=np.ascontiguousarray(np.asarray(z_px, dtype=np.float64).T),
        n_updates=None if n_updates is None else np.asarray(n_updates),
        pixel_var=None if pixel_var_px2 is None else np.asarray(pixel_var_px2, np.float64),
        anchor_rotation=np.ascontiguousarray(np.asarray(R0, dtype=np.float64).reshape(M, 9).T),
        anchor_center=np.ascontiguousarray(np.asarray(c0, dtype=np.float64).T),
    )
    kernel = IdpKernel(rational=rational)
    return run_kernel(kernel, block, Camera.of(K, pose), params).step_result()
