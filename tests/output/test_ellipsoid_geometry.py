"""The trimmed ellipsoid geometry and quaternion conversion equal the plain scipy path bit
for bit (the marker bytes depend on them), degenerate covariances included."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from output_helpers import reference_ellipsoid_geometry
from scipy.spatial.transform import Rotation

from ratkf_cli.output import conventions, ellipsoids


def _assert_same_geometry(covariances: NDArray[np.float64]) -> None:
    for fast, reference in zip(
        ellipsoids.ellipsoid_geometry(covariances),
        reference_ellipsoid_geometry(covariances),
        strict=True,
    ):
        np.testing.assert_array_equal(fast, reference)
        assert fast.tobytes() == reference.tobytes()  # signed zeros too


def _spd(rng: np.random.Generator, n: int, sigmas: NDArray[np.float64]) -> NDArray[np.float64]:
    axes = Rotation.random(n, random_state=rng).as_matrix()
    return np.einsum("nij,nj,nkj->nik", axes, sigmas**2, axes)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 300), log_scale=st.floats(-8.0, 6.0))
def test_random_covariances(seed: int, n: int, log_scale: float) -> None:
    rng = np.random.default_rng(seed)
    _assert_same_geometry(_spd(rng, n, 10.0**log_scale * rng.uniform(1e-3, 1.0, size=(n, 3))))


@pytest.mark.parametrize(
    "sigmas",
    [
        (1.0, 1.0, 1.0),  # all equal
        (0.01, 0.01, 5.0),  # two equal: the undelayed initialisation's flat ellipsoid
        (0.2, 3.0, 3.0),
        (1e-9, 1.0, 1.0),  # near singular
        (0.0, 1.0, 2.0),  # singular
        (1e-12, 1e-12, 1e-12),  # tiny
        (1e6, 1e6, 3e6),  # huge
    ],
)
def test_degenerate_spectra(rng: np.random.Generator, sigmas: tuple[float, float, float]) -> None:
    _assert_same_geometry(_spd(rng, 200, np.tile(np.array(sigmas), (200, 1))))


def test_diagonal_zero_and_asymmetric(rng: np.random.Generator) -> None:
    diagonal = np.zeros((6, 3, 3))
    diagonal[:, (0, 1, 2), (0, 1, 2)] = [
        [1, 2, 3],
        [3, 2, 1],
        [2, 2, 2],
        [1, 1, 4],
        [0, 0, 0],
        [5, 0, 5],
    ]
    _assert_same_geometry(diagonal)
    _assert_same_geometry(np.tile(np.eye(3), (3, 1, 1)))
    asymmetric = _spd(rng, 50, rng.uniform(0.1, 1.0, size=(50, 3)))
    asymmetric[:, 0, 1] += 1e-9  # symmetrised inside
    _assert_same_geometry(asymmetric)
    negative = _spd(rng, 20, rng.uniform(0.1, 1.0, size=(20, 3)))
    negative[:, 2, 2] -= 5.0  # a negative eigenvalue: clamped to 0
    _assert_same_geometry(negative)


@pytest.mark.parametrize("noise", [0.0, 1e-15, 1e-14, 3e-14, 3e-13, 1e-12, 1e-9, 1e-3])
def test_rotation_quat_equals_scipy(rng: np.random.Generator, noise: float) -> None:
    """Around scipy's own tolerance (1e-12) too: the fast path is taken only well below it."""
    matrices = Rotation.random(500, random_state=rng).as_matrix()
    matrices = matrices + rng.normal(0.0, noise, size=matrices.shape)
    expected = Rotation.from_matrix(matrices).as_quat()
    assert conventions.rotation_quat_xyzw(matrices).tobytes() == expected.tobytes()
    for matrix, quat in zip(matrices[:50], expected[:50], strict=True):  # one pose at a time
        assert conventions.rotation_quat_xyzw(matrix).tobytes() == quat.tobytes()


def test_rotation_quat_rejects_reflections_as_scipy(rng: np.random.Generator) -> None:
    reflection = Rotation.random(random_state=rng).as_matrix() @ np.diag([1.0, 1.0, -1.0])
    with pytest.raises(ValueError, match="determinant"):
        conventions.rotation_quat_xyzw(reflection)
    with pytest.raises(ValueError, match="determinant"):
        conventions.rotation_quat_xyzw(np.stack([np.eye(3), reflection]))
