"""The paper's 2-D example (Féraud et al. 2011, Sections II and III-B): ``h = y / x``.

Set-up (our numbers; the paper does not give its true point): the first observer at the
origin looks along ``x`` (the depth) and sees the true point ``(4, 1)``. The state is
initialised on that line of sight at depth ``x = 10``, i.e. at ``(10, 2.5)``, with a flat
ellipse: σ = 5 along the line of sight, 1e-5 across it. The observer moves 3 units to
the right (``T = (0, 3)``, no rotation) and observes ``h = (1 − 3) / 4 = −0.5`` with a
noise σ = 1e-6, while the prior predicts ``(2.5 − 3) / 10 = −0.05``.

- Plain EKF (eq. 1–4): the point jumps to ≈ ``(−5.0, −1.25)``, behind both observers.
- Rational (eq. 11–12): ``r ≈ 0.4`` and the point lands on ``(4, 1)``, the intersection of
  the two lines of sight (for this flat ellipse the step is along the first line of sight,
  which the full EKF step overshoots: it would need 6 of its 15 units of depth).
"""

from __future__ import annotations

import numpy as np
import pytest
from estimation_helpers import make_pose

from ratkf_cli.estimation import (
    FLAG_CHEIRALITY_GUARD,
    FLAG_CORRECTED,
    FLAG_NEGATIVE_DEPTH,
    STATUS_DIVERGED,
    STATUS_TRACKED,
    FilterParams,
    make_filter,
    rational_coefficients,
)

TRUE = np.array([4.0, 1.0])  # (x = depth, y = lateral)
INIT_DEPTH = 10.0
SIGMA_ALONG = 5.0
SIGMA_ACROSS = 1e-5
SIGMA_OBS = 1e-6
T2 = np.array([0.0, 3.0])


def _prior() -> tuple[np.ndarray, np.ndarray]:
    e = TRUE / np.linalg.norm(TRUE)
    x0 = TRUE * (INIT_DEPTH / TRUE[0])
    n = np.array([-e[1], e[0]])
    P0 = SIGMA_ALONG**2 * np.outer(e, e) + SIGMA_ACROSS**2 * np.outer(n, n)
    return x0, P0


def _update_2d(x: np.ndarray, P: np.ndarray, T: np.ndarray, obs: float, rational: bool):
    """Paper eq. 1–4 (EKF) and eq. 11–12 (rational) for h = (y − Ty) / (x − Tx)."""
    De = x[0] - T[0]
    N = x[1] - T[1]
    est = N / De
    H = np.array([-N / De**2, 1.0 / De])  # paper eq. 2
    S = H @ P @ H + SIGMA_OBS**2
    G = P @ H / S  # paper eq. 1
    delta = obs - est
    s = G * delta
    # paper eq. 12: r = (obs − est) De / (([0 1] − obs [1 0]) G Δ)
    r = float(rational_coefficients(obs, N, De, s[1], s[0])) if rational else 1.0
    omega = r * G
    x_new = x + omega * delta  # eq. 11
    P_new = P - np.outer(omega, H @ P)  # eq. 11
    return x_new, P_new, r


def test_2d_ekf_goes_behind_the_observer_and_rational_lands_on_the_intersection() -> None:
    x0, P0 = _prior()
    obs = (TRUE[1] - T2[1]) / (TRUE[0] - T2[0])
    assert obs == pytest.approx(-0.5)

    x_ekf, P_ekf, _ = _update_2d(x0, P0, T2, obs, rational=False)
    assert x_ekf[0] < 0.0  # negative depth: behind both observers
    np.testing.assert_allclose(x_ekf, [-5.0, -1.25], atol=1e-3)

    x_rat, P_rat, r = _update_2d(x0, P0, T2, obs, rational=True)
    assert 0.0 < r < 1.0
    assert r == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_allclose(x_rat, TRUE, atol=1e-6)  # the triangulated point
    # The corrected covariance is larger than the EKF's (paper Fig. 5 vs Fig. 4) and PSD.
    assert np.trace(P_rat) > np.trace(P_ekf)
    assert np.linalg.eigvalsh(0.5 * (P_rat + P_rat.T)).min() > -1e-12


def test_2d_rule_is_the_root_of_the_matching_condition() -> None:
    """r makes the corrected prediction equal the observation exactly (paper eq. 5–7)."""
    x0, P0 = _prior()
    obs = -0.5
    x_rat, _, r = _update_2d(x0, P0, T2, obs, rational=True)
    assert (x_rat[1] - T2[1]) / (x_rat[0] - T2[0]) == pytest.approx(obs, abs=1e-12)


@pytest.mark.parametrize("method", ["ekf", "rational"])
def test_bank_reproduces_the_2d_example(method: str) -> None:
    """The same example through the bank: camera optical z = paper x, camera x = paper y."""
    params = FilterParams(
        init_depth_m=INIT_DEPTH, init_depth_sigma_m=SIGMA_ALONG, pixel_sigma_px=SIGMA_OBS
    )
    bank = make_filter(method, params)
    K = np.eye(3)  # f = 1: pixels are tangents, like h = y / x
    ids = np.array([42], dtype=np.uint64)
    bank.initialize(
        ids, np.array([[0.25, 0.0]]), np.array([[0.25, 0.0]]), K, make_pose(np.eye(3), np.zeros(3))
    )
    batch = bank.update(ids, np.array([[-0.5, 0.0]]), K, make_pose(np.eye(3), [3.0, 0.0, 0.0]))
    tab = bank.table()
    X = tab.positions_xyz[0]
    if method == "ekf":
        assert batch.r[0] == 1.0
        assert batch.depth_after[0] < 0.0
        np.testing.assert_allclose(X, [-1.25, 0.0, -5.0], atol=1e-3)
        assert tab.status[0] == STATUS_DIVERGED
        assert batch.flags[0] & FLAG_NEGATIVE_DEPTH
        assert bank.diverged_total == 1
    else:
        x0, P0 = _prior()
        _, _, r2d = _update_2d(x0, P0, T2, -0.5, rational=True)
        assert 0.0 < batch.r[0] < 1.0
        assert batch.r[0] == pytest.approx(r2d, abs=1e-9)
        assert batch.r_dims[0, 1] == 1.0  # v: no innovation, no root
        np.testing.assert_allclose(X, [1.0, 0.0, 4.0], atol=1e-6)
        assert tab.status[0] == STATUS_TRACKED
        assert batch.flags[0] == FLAG_CORRECTED
        assert not batch.flags[0] & FLAG_CHEIRALITY_GUARD
        assert bank.diverged_total == 0
