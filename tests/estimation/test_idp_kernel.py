"""The inverse-depth kernel is element-wise: a batch gives, bit for bit, what its parts
give alone (its products of K Rᵀ with the anchor rotations, the Jacobian rows and the
offsets are evaluated several rows per call: a broadcast that mixed landmarks or rows
would show here). Parts of 8 landmarks, pinhole K: a single landmark can differ from its
batch by an ulp (numpy's one-element loops round some operations differently; measured
before the row blocks too)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from stack_wrappers import idp_batch_update

from ratkf_cli.estimation import FilterParams
from ratkf_cli.geometry.pose import CameraPose

FIELDS = (
    "positions_xyz",
    "covariances",
    "applied",
    "diverged",
    "innovation",
    "nis",
    "r_dims",
    "r",
    "depth_before",
    "depth_after",
    "sigma_depth",
    "flags",
)


@pytest.mark.parametrize("rational", [False, True])
@pytest.mark.parametrize("with_cov", [True, False])
def test_idp_batch_update_is_element_wise(rational: bool, with_cov: bool) -> None:
    rng = np.random.default_rng(11)
    m = 40
    R0 = Rotation.random(m, random_state=12).as_matrix()
    c0 = rng.normal(size=(m, 3))
    y = np.column_stack(
        [rng.normal(0.0, 0.5, m), rng.normal(0.0, 0.5, m), rng.uniform(-0.1, 1.0, m)]
    )
    A = rng.normal(size=(m, 3, 3)) * 0.01
    P = A @ A.transpose(0, 2, 1) + 1e-3 * np.eye(3)
    K = np.array([[500.0, 0.3, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
    pose = CameraPose(
        stamp_ns=1,
        rotation_wc=Rotation.random(random_state=13).as_matrix(),
        center_w=rng.normal(size=3),
        covariance=np.diag(rng.uniform(1e-6, 1e-3, 6)) if with_cov else None,
        pivot_w=rng.normal(size=3),
    )
    z = rng.uniform(0.0, 640.0, (m, 2))
    var = rng.uniform(0.5, 2.0, m)
    params = FilterParams(gate_nis=None)
    n_upd = np.full(m, 5)
    full = idp_batch_update(
        y, P, R0, c0, z, K, pose, params, rational=rational, n_updates=n_upd, pixel_var_px2=var
    )
    assert full.applied.any() and not full.applied.all()
    for i in range(0, m, 8):  # batches of 8 landmarks
        sl = slice(i, i + 8)
        one = idp_batch_update(
            y[sl],
            P[sl],
            R0[sl],
            c0[sl],
            z[sl],
            K,
            pose,
            params,
            rational=rational,
            n_updates=n_upd[sl],
            pixel_var_px2=var[sl],
        )
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(one, f), getattr(full, f)[sl], err_msg=f)
