"""Scene generators and a straightforward np.linalg reference of the landmark update."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ratkf_cli.estimation import (
    FLAG_CHEIRALITY_GUARD,
    FLAG_CORRECTED,
    FLAG_GATED,
    FLAG_NEGATIVE_DEPTH,
    FilterParams,
)
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.geometry.transforms import skew

K_VGA = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def make_pose(
    rotation_wc: NDArray[np.float64],
    center_w: NDArray[np.float64],
    covariance: NDArray[np.float64] | None = None,
    pivot_w: NDArray[np.float64] | None = None,
    stamp_ns: int = 0,
) -> CameraPose:
    """A CameraPose; the pivot defaults to the camera centre."""
    c = np.asarray(center_w, dtype=np.float64)
    return CameraPose(
        stamp_ns=stamp_ns,
        rotation_wc=np.asarray(rotation_wc, dtype=np.float64),
        center_w=c,
        covariance=covariance,
        pivot_w=c.copy() if pivot_w is None else np.asarray(pivot_w, dtype=np.float64),
    )


def project(points_w: NDArray[np.float64], K: NDArray[np.float64], pose: CameraPose):
    """(M, 2) pixels of world points (no checks)."""
    q = (points_w - pose.center_w) @ pose.rotation_wc
    n = q @ K.T
    return n[:, :2] / n[:, 2:3]


def random_intrinsics(rng: np.random.Generator) -> NDArray[np.float64]:
    """A plausible pinhole K with slightly different fx, fy and an off-centre principal point."""
    f = rng.uniform(200.0, 1200.0)
    return np.array(
        [
            [f * rng.uniform(0.95, 1.05), 0.0, rng.uniform(200.0, 440.0)],
            [0.0, f, rng.uniform(150.0, 330.0)],
            [0.0, 0.0, 1.0],
        ]
    )


def random_pose_covariance(rng: np.random.Generator) -> NDArray[np.float64]:
    """A random SPD 6×6 pose covariance: centimetres and tenths of degrees."""
    A = rng.normal(size=(6, 6)) * np.r_[[0.02] * 3, [0.003] * 3][:, None]
    return A @ A.T + np.diag([1e-6] * 3 + [1e-8] * 3)


@dataclass
class GenericProblem:
    """Arbitrary priors in front of a camera and arbitrary observations."""

    x: NDArray[np.float64]
    P: NDArray[np.float64]
    z: NDArray[np.float64]
    K: NDArray[np.float64]
    pose: CameraPose
    n_updates: NDArray[np.uint32]


def generic_problem(
    rng: np.random.Generator, m: int, *, with_cov: bool, innovation_px: float
) -> GenericProblem:
    """``m`` random SPD priors in front of a random camera, observations ``h + U(±innov)``."""
    K = random_intrinsics(rng)
    R = Rotation.random(random_state=rng).as_matrix()
    c = rng.normal(scale=3.0, size=3)
    depth = rng.uniform(0.05, 30.0, m)
    uv = np.column_stack([rng.uniform(0, 640, m), rng.uniform(0, 480, m)])
    ray = np.column_stack([uv, np.ones(m)]) @ np.linalg.inv(K).T
    x = c + (ray * depth[:, None]) @ R.T
    scales = 10.0 ** rng.uniform(-3, 1, (m, 3))
    A = rng.normal(size=(m, 3, 3)) * scales[:, :, None]
    P = A @ A.transpose(0, 2, 1) + 1e-9 * np.eye(3)
    cov = random_pose_covariance(rng) if with_cov else None
    pose = make_pose(R, c, cov, pivot_w=c + rng.normal(scale=0.5, size=3))
    z = project(x, K, pose) + rng.uniform(-innovation_px, innovation_px, (m, 2))
    n_updates = rng.integers(0, 6, m).astype(np.uint32)
    return GenericProblem(x, P, z, K, pose, n_updates)


@dataclass
class ReferenceResult:
    x: NDArray[np.float64]
    P: NDArray[np.float64]
    nis: NDArray[np.float64]
    r: NDArray[np.float64]
    r_dims: NDArray[np.float64]
    flags: NDArray[np.uint8]
    applied: NDArray[np.bool_]


def reference_update(
    x: NDArray[np.float64],
    P: NDArray[np.float64],
    z: NDArray[np.float64],
    K: NDArray[np.float64],
    pose: CameraPose,
    params: FilterParams,
    *,
    rational: bool,
    n_updates: NDArray[np.uint32],
) -> ReferenceResult:
    """Textbook per-landmark update with np.linalg (the slow, obvious version)."""
    R, t = pose.rotation_wc, pose.center_w
    m = x.shape[0]
    out_x, out_P = x.copy(), P.copy()
    nis_a, r_a, flags = np.zeros(m), np.zeros(m), np.zeros(m, dtype=np.uint8)
    rd = np.ones((m, 2))
    applied = np.zeros(m, dtype=bool)
    for i in range(m):
        X, Pi = x[i], P[i]
        q = R.T @ (X - t)
        if q[2] <= params.min_depth_m:
            if q[2] <= 0:
                flags[i] |= FLAG_NEGATIVE_DEPTH
            continue
        n = K @ q
        h = n[:2] / n[2]
        H = (K[:2] - np.outer(h, K[2])) @ R.T / n[2]
        Rz = params.pixel_sigma_px**2 * np.eye(2)
        if pose.covariance is not None:
            B = np.hstack([-np.eye(3), skew(X - pose.pivot_w)])
            Rz = Rz + H @ B @ pose.covariance @ B.T @ H.T
        S = H @ Pi @ H.T + Rz
        Sinv = np.linalg.inv(S)
        G = Pi @ H.T @ Sinv
        d = z[i] - h
        s = G @ d
        nis_a[i] = d @ Sinv @ d
        r = 1.0
        if rational:
            ks = K @ (R.T @ s)
            for j in range(2):
                tau = (z[i, j] * n[2] - n[j]) / (ks[j] - z[i, j] * ks[2])
                if np.isfinite(tau) and 0 < tau < 1:
                    rd[i, j] = tau
            r = rd[i].min()
            floor = max(params.min_depth_m, params.guard_depth_fraction * q[2])
            dnew = R[:, 2] @ (X + r * s - t)
            if dnew < floor:
                r = (floor - q[2]) / (R[:, 2] @ s)
                flags[i] |= FLAG_CHEIRALITY_GUARD
        if (
            params.gate_nis is not None
            and n_updates[i] >= params.gate_min_updates
            and nis_a[i] > params.gate_nis
        ):
            flags[i] = FLAG_GATED
            continue
        applied[i] = True
        r_a[i] = r
        if r < 1:
            flags[i] |= FLAG_CORRECTED
        out_x[i] = X + r * G @ d  # X⁺ = X + Ω Δ
        Pn = Pi - r * G @ H @ Pi  # P⁺ = P − Ω H P
        out_P[i] = 0.5 * (Pn + Pn.T)
        if R[:, 2] @ (out_x[i] - t) <= 0:
            flags[i] |= FLAG_NEGATIVE_DEPTH
    return ReferenceResult(out_x, out_P, nis_a, r_a, rd, flags, applied)
