"""Anchored inverse-depth coordinates: conversions to and from Cartesian, initial state.

``y = (α, β, ρ)`` in the anchor camera (rotation ``R0``, centre ``c0``), ``X = c0 + R0 m / ρ``
with ``m = (α, β, 1)`` (see :mod:`~ratkf_cli.estimation.idp`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.kernel import FULL, UPPER
from ratkf_cli.estimation.noise import shared_ray_noise
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.scratch import chunks, scratch

__all__ = [
    "MIN_OUTPUT_RHO",
    "idp_initial_state",
    "idp_to_xyz",
    "idp_to_xyz_components",
    "xyz_to_idp",
]

#: Smallest inverse depth used to convert to Cartesian output, 1/m (a point 10⁶ m away):
#: keeps the table finite for a landmark estimated at infinity.
MIN_OUTPUT_RHO = 1e-6


def idp_to_xyz(
    y: NDArray[np.float64],
    P: NDArray[np.float64],
    R0: NDArray[np.float64],
    c0: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cartesian points and covariances of inverse-depth landmarks.

    Args:
        y: ``(M, 3)`` ``(α, β, ρ)``.
        P: ``(M, 3, 3)`` covariance of ``y`` (symmetric: its upper triangle is used).
        R0: ``(M, 3, 3)`` anchor rotations (camera → world).
        c0: ``(M, 3)`` anchor centres, metres.

    Returns:
        ``X = c0 + R0 m / ρ`` ``(M, 3)`` and ``J P Jᵀ`` ``(M, 3, 3)`` with
        ``J = [R0₀/ρ, R0₁/ρ, −R0 m/ρ²]``; ``ρ`` is clamped to at least
        :data:`MIN_OUTPUT_RHO` so both are finite. Wraps :func:`idp_to_xyz_components`.
    """
    y_a = np.asarray(y, dtype=np.float64)
    M = y_a.shape[0]
    return idp_to_xyz_components(
        np.ascontiguousarray(y_a.T),
        np.ascontiguousarray(np.asarray(P, dtype=np.float64).reshape(M, 9)[:, UPPER].T),
        np.ascontiguousarray(np.asarray(R0, dtype=np.float64).reshape(M, 9).T),
        np.ascontiguousarray(np.asarray(c0, dtype=np.float64).T),
    )


def idp_to_xyz_components(
    yc: NDArray[np.float64],
    Pc: NDArray[np.float64],
    R0c: NDArray[np.float64],
    c0c: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`idp_to_xyz` on component rows (the storage layout of the bank).

    Args:
        yc: ``(3, M)`` rows ``α, β, ρ``.
        Pc: ``(6, M)`` upper triangle of their covariance (``P00 P01 P02 P11 P12 P22``).
        R0c: ``(9, M)`` anchor rotations, row ``3 k + j`` = ``R0[k, j]``.
        c0c: ``(3, M)`` anchor centres, metres.

    Returns:
        New C-contiguous arrays: ``X`` ``(M, 3)`` metres and ``J P Jᵀ`` ``(M, 3, 3)`` m².
    """
    M = yc.shape[1]
    X = np.empty((M, 3))
    Px_out = np.empty((M, 3, 3))
    for s in chunks(M):
        m = s.stop - s.start
        w = scratch("idp-xyz", 53, m)
        rho = np.maximum(yc[2, s], MIN_OUTPUT_RHO, out=w[0])
        R0 = R0c[:, s].reshape(3, 3, m)  # R0[k, j]
        ray = np.multiply(R0[:, 0], yc[0, s], out=w[1:4])  # R0 m, m = (α, β, 1)
        ray += np.multiply(R0[:, 1], yc[1, s], out=w[4:7])
        ray += R0[:, 2]
        Xv = X[s].T
        np.divide(ray, rho, out=Xv)
        Xv += c0c[:, s]
        J = w[7:16].reshape(3, 3, m)  # J[k, j] = ∂X_k/∂y_j
        np.divide(R0[:, 0:2], rho, out=J[:, 0:2])
        rho2 = np.multiply(rho, rho, out=w[16])
        np.divide(ray, rho2, out=J[:, 2])
        np.negative(J[:, 2], out=J[:, 2])
        Pf = Pc[:, s].take(FULL, axis=0, out=w[17:26]).reshape(3, 3, m)
        JP = w[26:35].reshape(3, 3, m)  # (J P)[k, l] = Σ_j J[k, j] P[j, l]
        t = w[35:44].reshape(3, 3, m)
        np.multiply(J[:, 0:1], Pf[0], out=JP)
        for j in (1, 2):
            JP += np.multiply(J[:, j : j + 1], Pf[j], out=t)
        Px = w[44:53].reshape(3, 3, m)  # (J P Jᵀ)[k, l] = Σ_j (J P)[k, j] J[l, j]
        np.multiply(JP[:, None, 0], J[None, :, 0], out=Px)
        for j in (1, 2):
            Px += np.multiply(JP[:, None, j], J[None, :, j], out=t)
        ov = Px_out[s].transpose(1, 2, 0)
        np.add(Px, Px.transpose(1, 0, 2), out=ov)  # symmetrised
        ov *= 0.5
    return X, Px_out


def xyz_to_idp(
    X: NDArray[np.float64], R0: NDArray[np.float64], c0: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``y = (qx/qz, qy/qz, 1/qz)`` of world points, ``q = R0ᵀ (X − c0)``, and ``∂y/∂X``.

    Returns:
        ``y`` ``(M, 3)`` and the Jacobian ``(M, 3, 3)``.
    """
    q = np.einsum("mji,mj->mi", R0, X - c0)
    iz = 1.0 / q[:, 2]
    y = np.column_stack((q[:, 0] * iz, q[:, 1] * iz, iz))
    Jq = np.zeros((X.shape[0], 3, 3))
    Jq[:, 0, 0] = iz
    Jq[:, 0, 2] = -q[:, 0] * iz * iz
    Jq[:, 1, 1] = iz
    Jq[:, 1, 2] = -q[:, 1] * iz * iz
    Jq[:, 2, 2] = -iz * iz
    return y, Jq @ R0.transpose(0, 2, 1)


def idp_initial_state(
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    pose_cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Undelayed inverse-depth state of new landmarks anchored at the current camera.

    ``(α, β)`` from ``K⁻¹ (u, v, 1)``, ``ρ₀ = 1 / init_depth_m``; the pixel and pose noise
    of :func:`~ratkf_cli.estimation.noise.initial_ray_noise` carried into ``y`` through
    ``∂y/∂X``, plus :attr:`FilterParams.inverse_depth_sigma`² on ``ρ``.

    Args:
        z_px: ``(k, 2)`` undistorted pixels; ``K`` ``(3, 3)`` intrinsics.
        R: ``(3, 3)`` camera → world rotation; ``t``: ``(3,)`` camera centre, metres.
        pose_cov: ``(6, 6)`` pose covariance or ``None``; ``pivot``: ``(3,)`` its pivot.
        params: ``init_depth_m``, ``pixel_sigma_px``, ``inverse_depth_sigma``.

    Returns:
        ``y0`` ``(k, 3)`` and its covariance ``(k, 3, 3)`` (symmetric).
    """
    x0, _, C, ray_c = shared_ray_noise(z_px, K, R, t, pose_cov, pivot, params)
    k = z_px.shape[0]
    _, Jy = xyz_to_idp(x0, np.broadcast_to(R, (k, 3, 3)), np.broadcast_to(t, (k, 3)))
    y0 = np.column_stack((ray_c[:, 0], ray_c[:, 1], np.full(k, 1.0 / float(params.init_depth_m))))
    P0 = Jy @ C @ Jy.transpose(0, 2, 1)  # pixel and pose noise, in y
    P0[:, 2, 2] += params.inverse_depth_sigma**2
    return y0, 0.5 * (P0 + P0.transpose(0, 2, 1))
