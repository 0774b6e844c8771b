"""Multi-frame scenarios: the product's headline (rational keeps every landmark, EKF loses many).

Camera (f = 500 px, 640×480) translating 5 cm per frame, 20 frames, 300 points at 1.5–6 m
spread over the image, undelayed initialisation at depth 10 m with σ = 5 m along the ray,
0.5 px Gaussian pixel noise (and the filters told 0.5 px). Measured with these seeds:

=========  ======================  =====================  ====================
motion     rational diverged       ekf diverged (of 300)  rational median err
=========  ======================  =====================  ====================
sideways   0                       181                    0.23 %
diagonal   0                       205                    0.18 %
forward    0                       60                     0.54 %
=========  ======================  =====================  ====================

The relative error is ``‖X̂ − X‖ / ‖X − c_last‖`` (c_last the last camera centre).
"""

from __future__ import annotations

import numpy as np
import pytest
from estimation_helpers import K_VGA, make_pose, project

from ratkf_cli.estimation import STATUS_DIVERGED, FilterParams, make_filter

N_POINTS = 300
N_FRAMES = 20


def _run(method: str, step: np.ndarray, seed: int = 0):
    rng = np.random.default_rng(seed)
    Z = rng.uniform(1.5, 6.0, N_POINTS)
    uv = np.column_stack([rng.uniform(20, 620, N_POINTS), rng.uniform(20, 460, N_POINTS)])
    X = (np.column_stack([uv, np.ones(N_POINTS)]) @ np.linalg.inv(K_VGA).T) * Z[:, None]
    ids = np.arange(N_POINTS, dtype=np.uint64)
    bank = make_filter(
        method, FilterParams(init_depth_m=10.0, init_depth_sigma_m=5.0, pixel_sigma_px=0.5)
    )
    r_late = []
    for k in range(N_FRAMES):
        pose = make_pose(np.eye(3), k * step, stamp_ns=k * 33_000_000)
        z = project(X, K_VGA, pose) + rng.normal(scale=0.5, size=(N_POINTS, 2))
        if k == 0:
            bank.initialize(ids, z, z, K_VGA, pose)
        else:
            batch = bank.update(ids, z, K_VGA, pose)
            if k >= 5:
                r_late.append(batch.r[batch.r > 0])
    tab = bank.table(ids)
    err = np.linalg.norm(tab.positions_xyz - X, axis=1) / np.linalg.norm(X - pose.center_w, axis=1)
    alive = tab.status != STATUS_DIVERGED
    return bank, err, alive, np.concatenate(r_late)


MOTIONS = {
    "sideways": np.array([0.05, 0.0, 0.0]),
    "diagonal": np.array([0.05, 0.04, 0.0]),
    "forward": np.array([0.0, 0.0, 0.05]),
}


@pytest.mark.parametrize("motion", list(MOTIONS))
def test_rational_keeps_every_landmark_and_converges(motion: str) -> None:
    bank, err, alive, r_late = _run("rational", MOTIONS[motion])
    assert bank.diverged_total == 0
    assert alive.all()
    assert np.median(err) < 0.03
    assert np.percentile(err, 90) < 0.05
    # Once converged, the correction rarely bites; it does not stall the filter.
    assert np.median(r_late) == 1.0
    assert (r_late < 0.1).mean() < 0.02


@pytest.mark.parametrize("motion", list(MOTIONS))
def test_ekf_diverges_clearly_more(motion: str) -> None:
    ekf, err, alive, _ = _run("ekf", MOTIONS[motion])
    assert ekf.diverged_total >= 0.15 * N_POINTS
    assert ekf.diverged_total == np.count_nonzero(~alive)


def test_sideways_headline_numbers() -> None:
    """The documented headline: sideways motion, median error of the surviving landmarks."""
    rat, err_r, _, _ = _run("rational", MOTIONS["sideways"])
    ekf, err_e, alive_e, _ = _run("ekf", MOTIONS["sideways"])
    assert rat.diverged_total == 0 and ekf.diverged_total > 150
    assert np.median(err_r) < 0.005
    assert np.median(err_r) < np.median(err_e[alive_e])
