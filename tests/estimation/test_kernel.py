"""The one kernel interface: every method's kernel behind the one chunk driver.

A batch cut into chunks gives, bit for bit, what it gives in one chunk (the driver hands
each kernel views of the block and of the result; a kernel that read or wrote outside its
chunk would show here), and the block's shape is checked before any kernel runs.
"""

from __future__ import annotations

import numpy as np
import pytest
from estimation_helpers import generic_problem

import ratkf_cli.estimation.scratch as scratch_module
from ratkf_cli.estimation import FilterParams
from ratkf_cli.estimation.idp import IdpKernel
from ratkf_cli.estimation.kernel import (
    Camera,
    ComponentStep,
    Kernel,
    LandmarkBlock,
    run_kernel,
    upper_rows,
)
from ratkf_cli.estimation.ukf import UkfKernel
from ratkf_cli.estimation.update import CartesianKernel

KERNELS: dict[str, Kernel] = {
    "ekf": CartesianKernel(rational=False),
    "rational": CartesianKernel(rational=True),
    "ukf": UkfKernel(),
    "idp": IdpKernel(rational=False),
    "idp-rational": IdpKernel(rational=True),
}
FIELDS = ComponentStep.__dataclass_fields__


def _block(seed: int, m: int, with_cov: bool) -> tuple[LandmarkBlock, Camera]:
    rng = np.random.default_rng(seed)
    prob = generic_problem(rng, m, with_cov=with_cov, innovation_px=30.0)
    R0 = np.linalg.qr(rng.normal(size=(m, 3, 3)))[0]
    axis = R0[:, :, 2]
    center = prob.x - axis * rng.uniform(-1.0, 5.0, (m, 1))  # some points behind
    block = LandmarkBlock(
        state=np.ascontiguousarray(prob.x.T),
        cov=upper_rows(prob.P),
        z=np.ascontiguousarray(prob.z.T),
        n_updates=prob.n_updates,
        pixel_var=rng.uniform(0.5, 2.0, m),
        anchor_axis=np.ascontiguousarray(axis.T),
        anchor_offset=np.einsum("mk,mk->m", axis, center),
        anchor_center=np.ascontiguousarray(center.T),
        anchor_rotation=np.ascontiguousarray(R0.reshape(m, 9).T),
    )
    return block, Camera.of(prob.K, prob.pose)


@pytest.mark.parametrize("method", sorted(KERNELS))
@pytest.mark.parametrize("with_cov", [False, True])
def test_chunked_batch_equals_one_chunk(
    method: str, with_cov: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    block, camera = _block(3, 45, with_cov)
    params = FilterParams(gate_nis=2.0, gate_min_updates=2)
    whole = run_kernel(KERNELS[method], block, camera, params)
    monkeypatch.setattr(scratch_module, "CHUNK", 8)  # 6 chunks, the last one of 5
    parts = run_kernel(KERNELS[method], block, camera, params)
    assert whole.applied.any() and not whole.applied.all()
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(parts, name), getattr(whole, name), err_msg=name)


def test_driver_writes_the_state_into_the_given_arrays() -> None:
    block, camera = _block(5, 10, False)
    x_out, P_out = np.empty((3, 10)), np.empty((6, 10))
    res = run_kernel(KERNELS["rational"], block, camera, FilterParams(), x_out, P_out)
    assert res.state_xyz is x_out and res.state_cov is P_out
    assert np.isfinite(x_out).all() and np.isfinite(P_out).all()


def test_driver_rejects_a_mis_shaped_block() -> None:
    block, camera = _block(7, 4, False)
    bad = LandmarkBlock(state=block.state, cov=block.cov[:3], z=block.z)
    with pytest.raises(ValueError, match=r"expected \(3, M\), \(6, M\), \(2, M\)"):
        run_kernel(KERNELS["ekf"], bad, camera, FilterParams())
