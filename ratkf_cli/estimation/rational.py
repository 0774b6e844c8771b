"""The rational gain correction of Féraud et al. (FUSION 2011), as a pure function."""

from __future__ import annotations

from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["rational_coefficients", "rational_coefficients_into"]


def rational_coefficients(
    z: ArrayLike,
    numer: ArrayLike,
    denom: ArrayLike,
    step_numer: ArrayLike,
    step_denom: ArrayLike,
    *,
    out: NDArray[np.float64] | None = None,
    work: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> NDArray[np.float64]:
    """Correction coefficient ``r_i = min(1, τ_i)`` of one observed coordinate (eq. 12, 15).

    The coordinate is a quotient of two functions linear in the state,
    ``h_i(X) = N_i(X) / D(X)``. Along the Kalman step ``X(τ) = X + τ s`` (``s = G Δ``) the
    residual ``z_i D(X(τ)) − N_i(X(τ))`` is linear in ``τ`` and vanishes at::

        τ_i = (z_i D − N_i) / (dN_i − z_i dD)        # paper eq. 12 / 15

    where ``dN_i`` and ``dD`` are the changes of the numerator and the denominator along
    the full step (for a camera ``dN_i = K_i Rᵀ s``, ``dD = K3 Rᵀ s``; for the paper's
    ``h = y/x`` example ``dN = s_y``, ``dD = s_x``). ``τ_i`` is the step at which the
    prediction of coordinate ``i`` equals its observation; a full Kalman step (``τ = 1``)
    beyond it overshoots. The paper's rule: ``r_i = min(1, τ_i)`` when ``τ_i`` is a finite
    positive number, else ``r_i = 1`` (no positive root: the step never reaches the
    observation in that coordinate). The gain is scaled by ``r = min_i r_i`` (the caller
    takes the minimum over the coordinates: "the smallest value is chosen").

    Known behaviour of the rule (kept as in the paper): when one coordinate already
    matches its observation (``|Δ_i|`` of the order of the noise) while the step, driven
    by the other coordinate, moves it (correlated coordinates, e.g. a camera moving
    along its optical axis), ``τ_i`` is small and so is ``r``; that update then barely
    moves the state nor shrinks its covariance. It is consistent, only less informative.

    The function is element-wise: all arguments broadcast together.

    Args:
        z: observed coordinate (pixels for a camera).
        numer: numerator ``N_i`` at the prior state (pixel·metre for a camera).
        denom: denominator ``D`` at the prior state (metres for a camera: the depth).
        step_numer: change of the numerator along the full step ``s``.
        step_denom: change of the denominator along the full step ``s``.
        out: with ``work``, float64 arrays of the broadcast shape: the coefficients are
            written into ``out`` and ``work`` (two arrays) is overwritten, nothing is
            allocated (the hot path of the filter banks). The values are the same.
        work: see ``out``.

    Returns:
        float64 coefficients in ``(0, 1]``, broadcast shape of the arguments (``out``
        when given).
    """
    if out is not None and work is not None:
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return rational_coefficients_into(
                cast("NDArray[np.float64]", z),
                cast("NDArray[np.float64]", numer),
                cast("NDArray[np.float64]", denom),
                cast("NDArray[np.float64]", step_numer),
                cast("NDArray[np.float64]", step_denom),
                out,
                work,
            )
    z_a = np.asarray(z, dtype=np.float64)
    d = np.asarray(denom, dtype=np.float64)
    dd = np.asarray(step_denom, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # τ_i = (z_i D − N_i) / (dN_i − z_i dD)
        tau = (z_a * d - np.asarray(numer, dtype=np.float64)) / (
            np.asarray(step_numer, dtype=np.float64) - z_a * dd
        )
    # r_i = min(1, τ_i) if τ_i > 0 (finite) else 1; NaN compares False.
    return np.where((tau > 0.0) & (tau < 1.0), tau, 1.0)


def rational_coefficients_into(
    z: NDArray[np.float64],
    numer: NDArray[np.float64],
    denom: NDArray[np.float64],
    step_numer: NDArray[np.float64],
    step_denom: NDArray[np.float64],
    out: NDArray[np.float64],
    work: tuple[NDArray[np.float64], NDArray[np.float64]],
) -> NDArray[np.float64]:
    """:func:`rational_coefficients` into ``out`` (``work``: two arrays overwritten).

    The hot path of the filter kernels, which already run under
    ``np.errstate(divide="ignore", invalid="ignore", over="ignore")``: this function does
    not set it (a division by zero or an overflow warns unless the caller does). Float64
    arrays of one shape (or broadcasting to ``out``'s).

    Returns:
        ``out``, the coefficients in ``(0, 1]``.
    """
    num, den = work
    np.multiply(z, denom, out=num)  # τ_i = (z_i D − N_i) / (dN_i − z_i dD)
    np.subtract(num, numer, out=num)
    np.multiply(z, step_denom, out=den)
    np.subtract(step_numer, den, out=den)
    np.divide(num, den, out=num)
    np.fmin(num, 1.0, out=out)  # τ ≥ 1, +inf and NaN (fmin ignores it): 1
    # τ ≤ 0 (−inf and −0.0 included): 1, as max(τ, 1.0); the others are max(τ, 0.0) = τ.
    # Branch-free: a masked copy costs twice as much when the mask is half set.
    np.less_equal(out, 0.0, out=num)
    np.fmax(out, num, out=out)
    return out
