"""The rational coefficient rule ``r_i = min(1, τ_i)`` for finite positive ``τ_i``, else 1.

The in-place kernel (:func:`rational_coefficients_into`, branch-free) must give the same
bits as the rule written plainly, including at the special values a filter meets: ``τ``
zero of either sign, infinite, NaN (a ``0 / 0`` step), tiny and huge.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ratkf_cli.estimation.rational import rational_coefficients, rational_coefficients_into


def plain_rule(tau: np.ndarray) -> np.ndarray:
    r = np.ones_like(tau)
    for i, t in enumerate(tau):
        if np.isfinite(t) and t > 0.0:
            r[i] = min(1.0, t)
    return r


SPECIAL = [0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 1e308, -1e308, 5e-324, 0.5]


def test_special_quotients_follow_the_rule() -> None:
    # τ = num / den with num = z D − N and den = dN − z dD; z = 1, D = 0, dD = 0 gives
    # τ = −N / dN for every pair of specials
    pairs = np.array([(n, d) for n in SPECIAL for d in SPECIAL])
    neg_n, dn = pairs[:, 0], pairs[:, 1]
    m = len(pairs)
    z, D, dD = np.ones(m), np.zeros(m), np.zeros(m)
    out, work = np.empty(m), (np.empty(m), np.empty(m))
    with np.errstate(all="ignore"):
        got = rational_coefficients_into(z, -neg_n, D, dn, dD, out, work)
        tau = neg_n / dn
    assert got is out
    assert got.tobytes() == plain_rule(tau).tobytes()
    assert rational_coefficients(z, -neg_n, D, dn, dD).tobytes() == got.tobytes()


floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (5, 16), elements=floats))
def test_in_place_kernel_matches_the_plain_rule(a: np.ndarray) -> None:
    z, numer, denom, step_numer, step_denom = a
    with np.errstate(all="ignore"):
        tau = (z * denom - numer) / (step_numer - z * step_denom)
        got = rational_coefficients_into(
            z, numer, denom, step_numer, step_denom, np.empty(16), (np.empty(16), np.empty(16))
        )
    assert got.tobytes() == plain_rule(tau).tobytes()
