"""What is really uncertain in one observation and in an undelayed initialisation.

The noise model shared by every method (DESIGN.md, "The estimator"; README, "Consistent
covariances"):

- **Pixel noise** ``σpx`` (``--pixel-sigma``): white, independent between images.
- **Tracker drift** ``δ`` (``--tracker-drift``, px per image): a tracked feature slides
  on the texture (KLT matches a translated template, so scale and perspective changes
  move it a little at every image). The landmark's point is the one its *first* pixel
  saw, so the error of the ``k``-th later sighting relative to that point grows with the
  track's age ``k``. It grows roughly linearly (a slowly changing drift velocity, measured
  on KLT tracks: the median error is close to ``δ·k``), so the observation variance is::

      σ²(k) = σpx² + (δ k)²

  This error is correlated over time, which a filter with a static state cannot
  represent; growing the variance with the age down-weights the late, drifted sightings,
  so the information of a long track stays bounded instead of growing without limit.
- **Pose noise**: the camera pose covariance (``PoseWithCovariance``) is carried through
  the projection Jacobian into the observation noise at every update (``H B Σ Bᵀ Hᵀ``,
  :func:`~ratkf_cli.estimation.observation.pose_jacobian`) and, at the initialisation,
  through the Jacobian of the initial point with respect to the pose (below): the first
  pose's error moves the whole viewing ray.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.shared import content_key, shared

__all__ = [
    "initial_ray_noise",
    "initial_ray_state",
    "pixel_variance",
    "shared_ray_noise",
    "shared_ray_state",
    "skew_rows",
]

#: ``K⁻¹`` of the last few intrinsics (one camera per run, so usually one entry): the same
#: matrix np.linalg.inv gives, without its per-call cost at every image.
_KINV: dict[bytes, NDArray[np.float64]] = {}


def _inverse_intrinsics(K: NDArray[np.float64]) -> NDArray[np.float64]:
    key = np.ascontiguousarray(K, dtype=np.float64).tobytes()
    cached = _KINV.get(key)
    if cached is not None:
        return cached
    if len(_KINV) >= 8:
        _KINV.clear()
    Kinv = np.asarray(np.linalg.inv(K), dtype=np.float64)
    Kinv.setflags(write=False)
    _KINV[key] = Kinv
    return Kinv


def pixel_variance(
    params: FilterParams,
    age: NDArray[np.integer] | NDArray[np.floating],
    out: NDArray[np.float64] | None = None,
) -> NDArray[np.float64] | None:
    """Observation variance per pixel coordinate, ``σpx² + (δ k)²``, px².

    Args:
        params: ``pixel_sigma_px`` and ``tracker_drift_px``.
        age: ``(M,)`` images since the landmark's first sighting (1 at the first update).
        out: ``(M,)`` float64 array to write the variances into (may be ``age`` itself);
            ``None``: a new array.

    Returns:
        ``(M,)`` variances (``out`` when given), or ``None`` when the drift is zero (every
        landmark then has ``σpx²``; the update functions take ``None`` for that, at no
        extra cost).
    """
    drift = float(params.tracker_drift_px)
    if drift == 0.0:
        return None
    var: NDArray[np.float64] = np.multiply(age, drift, out=out, dtype=np.float64)
    np.square(var, out=var)
    var += float(params.pixel_sigma_px) ** 2
    return var


def skew_rows(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(M, 3, 3)`` skew matrices ``[a]×`` of ``(M, 3)`` vectors (``[a]× b = a × b``)."""
    S = np.zeros((a.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -a[:, 2], a[:, 1]
    S[:, 1, 0], S[:, 1, 2] = a[:, 2], -a[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -a[:, 1], a[:, 0]
    return S


def initial_ray_noise(
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    pose_cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Initial point on the viewing ray and the covariance of what moves the ray.

    The point is ``X₀ = t + d₀ R K⁻¹ (u, v, 1)`` (optical depth ``d₀ = init_depth_m``). What
    moves it, besides the unknown depth:

    - the pixel noise through ``∂X₀/∂(u, v) = d₀ R K⁻¹[:, :2]`` (exact at the image
      corners, where the ray is oblique);
    - the pose covariance ``Σ`` through ``∂X₀/∂(δt, δθ) = [I, −[X₀ − pivot]×]`` (the
      perturbation of :class:`~ratkf_cli.geometry.pose.CameraPose`).

    Args:
        z_px: ``(k, 2)`` undistorted pixels.
        K: ``(3, 3)`` intrinsics.
        R: ``(3, 3)`` camera → world rotation.
        t: ``(3,)`` camera centre.
        pose_cov: ``(6, 6)`` pose covariance or ``None``.
        pivot: ``(3,)`` pivot of the rotation perturbation.
        params: ``init_depth_m``, ``pixel_sigma_px``.

    Returns:
        ``x0`` ``(k, 3)``, ``e`` ``(k, 3)`` unit rays (world), ``C`` ``(k, 3, 3)`` the
        covariance of ``X₀`` from pixel and pose noise, ``ray_c`` ``(k, 3)`` the viewing
        rays in the camera scaled to optical ``z = 1``.
    """
    k = z_px.shape[0]
    d0 = float(params.init_depth_m)
    Kinv = _inverse_intrinsics(K)
    ray_c = np.column_stack([z_px, np.ones(k)]) @ Kinv.T  # K⁻¹ (u, v, 1)
    ray_c /= ray_c[:, 2:3]
    ray_w = ray_c @ R.T
    x0 = t + d0 * ray_w
    e = ray_w / np.linalg.norm(ray_w, axis=1, keepdims=True)
    # ∂X₀/∂(u, v) = d₀ R K⁻¹[:, :2]   (same for every pixel of a camera with K3 = (0, 0, 1))
    Juv = d0 * (R @ Kinv[:, :2])
    var_px = float(params.pixel_sigma_px) ** 2
    C = np.broadcast_to(var_px * (Juv @ Juv.T), (k, 3, 3)).copy()
    if pose_cov is not None:
        Jp = np.empty((k, 3, 6))
        Jp[:, :, :3] = np.eye(3)
        Jp[:, :, 3:] = -skew_rows(x0 - pivot)  # δX₀ = δt − [X₀ − pivot]× δθ
        C += Jp @ pose_cov @ Jp.transpose(0, 2, 1)
    return x0, e, C, ray_c


def initial_ray_state(
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    pose_cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Undelayed initial point on the viewing ray and its covariance (Cartesian methods).

    The covariance is flat: ``init_depth_sigma_m²`` along the unit ray ``e`` and, across
    it, the pixel and pose noise of :func:`initial_ray_noise` projected on the plane
    orthogonal to ``e``: ``P₀ = σd² e eᵀ + Π C Π``, ``Π = I − e eᵀ``.

    Returns:
        ``x0`` ``(k, 3)``, ``P0`` ``(k, 3, 3)`` (symmetric PSD), ``ray_c`` ``(k, 3)``.
    """
    x0, e, C, ray_c = initial_ray_noise(z_px, K, R, t, pose_cov, pivot, params)
    return _ray_state(x0, e, C, ray_c, params)


def _ray_state(
    x0: NDArray[np.float64],
    e: NDArray[np.float64],
    C: NDArray[np.float64],
    ray_c: NDArray[np.float64],
    params: FilterParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`initial_ray_state` from the result of :func:`initial_ray_noise`."""
    Pi = np.eye(3)[None] - e[:, :, None] * e[:, None, :]  # projector across the ray
    P0 = Pi @ C @ Pi + float(params.init_depth_sigma_m) ** 2 * (e[:, :, None] * e[:, None, :])
    return x0, 0.5 * (P0 + P0.transpose(0, 2, 1)), ray_c


def shared_ray_noise(
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    pose_cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`initial_ray_noise`, computed once for the banks that ask for the same image.

    Keyed by the content of the float64 arrays and the parameters it reads
    (:func:`~ratkf_cli.estimation.shared.shared`); the same values bit for bit, as
    read-only arrays.
    """
    kind = ("ray-noise", float(params.init_depth_m), float(params.pixel_sigma_px))
    key = content_key(z_px, K, R, t, pose_cov, pivot)
    return shared(kind, key, lambda: initial_ray_noise(z_px, K, R, t, pose_cov, pivot, params))


def shared_ray_state(
    z_px: NDArray[np.float64],
    K: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    pose_cov: NDArray[np.float64] | None,
    pivot: NDArray[np.float64],
    params: FilterParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`initial_ray_state`, computed once for the banks that ask for the same image.

    As :func:`shared_ray_noise` (whose result it reuses); read-only arrays.
    """
    kind = (
        "ray-state",
        float(params.init_depth_m),
        float(params.pixel_sigma_px),
        float(params.init_depth_sigma_m),
    )
    key = content_key(z_px, K, R, t, pose_cov, pivot)
    return shared(
        kind,
        key,
        lambda: _ray_state(*shared_ray_noise(z_px, K, R, t, pose_cov, pivot, params), params),
    )
