"""The paper's 2-D example ``h = y / x`` (Féraud et al. 2011, Sections II and III-B, Fig. 1-5).

Our numbers (the paper does not give its true point): the first observer at the origin
looks along ``x`` (the depth) and sees the true point ``(4, 1)``. The state is
initialised on that line of sight at depth ``x = 10``, i.e. ``(10, 2.5)``, with a flat
ellipse (σ = 5 along the line of sight, 1e-5 across). The observer moves 3 units to the
right (``T = (0, 3)``, no rotation) and observes ``h = (1 − 3)/4 = −0.5`` (σ = 1e-6)
while the prior predicts ``(2.5 − 3)/10 = −0.05``. The plain EKF (eq. 1-4) jumps behind
both observers, to about ``(−5, −1.25)``; the corrected update (eq. 11-12) has
``r = 0.4`` and lands on ``(4, 1)``, the intersection of the two lines of sight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.rational import rational_coefficients

__all__ = ["Example2D", "example_2d", "update_2d"]

TRUE_POINT = np.array([4.0, 1.0])
INIT_DEPTH = 10.0
SIGMA_ALONG = 5.0
SIGMA_ACROSS = 1e-5
SIGMA_OBS = 1e-6
SECOND_OBSERVER = np.array([0.0, 3.0])


@dataclass(frozen=True, slots=True, eq=False)
class Example2D:
    """Numbers behind Fig. 2-5: prior, plain and corrected updates."""

    true_point: NDArray[np.float64]
    observers: NDArray[np.float64]  # (2, 2)
    observation: float
    prior_x: NDArray[np.float64]
    prior_P: NDArray[np.float64]
    ekf_x: NDArray[np.float64]
    ekf_P: NDArray[np.float64]
    rational_x: NDArray[np.float64]
    rational_P: NDArray[np.float64]
    r: float


def update_2d(
    x: NDArray[np.float64],
    P: NDArray[np.float64],
    T: NDArray[np.float64],
    obs: float,
    sigma_obs: float,
    *,
    rational: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Paper eq. 1-4 (EKF) or eq. 11-12 (rational) for ``h = (y − Ty)/(x − Tx)``."""
    De = x[0] - T[0]
    N = x[1] - T[1]
    H = np.array([-N / De**2, 1.0 / De])  # paper eq. 2
    S = H @ P @ H + sigma_obs**2
    G = P @ H / S  # paper eq. 1
    delta = obs - N / De
    s = G * delta
    # paper eq. 12: r = (obs − est) De / (([0 1] − obs [1 0]) G Δ)
    r = float(rational_coefficients(obs, N, De, s[1], s[0])) if rational else 1.0
    x_new = x + r * s  # eq. 11
    P_new = P - r * np.outer(G, H @ P)  # eq. 11
    return x_new, 0.5 * (P_new + P_new.T), r


def example_2d() -> Example2D:
    """Run the example (deterministic)."""
    e = TRUE_POINT / np.linalg.norm(TRUE_POINT)
    n = np.array([-e[1], e[0]])
    x0 = TRUE_POINT * (INIT_DEPTH / TRUE_POINT[0])
    P0 = SIGMA_ALONG**2 * np.outer(e, e) + SIGMA_ACROSS**2 * np.outer(n, n)
    T = SECOND_OBSERVER
    obs = float((TRUE_POINT[1] - T[1]) / (TRUE_POINT[0] - T[0]))
    xe, Pe, _ = update_2d(x0, P0, T, obs, SIGMA_OBS, rational=False)
    xr, Pr, r = update_2d(x0, P0, T, obs, SIGMA_OBS, rational=True)
    return Example2D(TRUE_POINT.copy(), np.stack([np.zeros(2), T]), obs, x0, P0, xe, Pe, xr, Pr, r)
