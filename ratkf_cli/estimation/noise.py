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
- **Drift as a consider parameter** (``--drift-consider``, on by default): the drift term
  above is the per-update approximation of a drift *velocity* ``v`` (px per image, prior
  ``N(0, δ² I)``) shared by all the sightings of a track; a per-update variance cannot
  carry that correlation. The filters do not estimate ``v`` (the gain, hence the
  estimate, is unchanged), but they carry how much their estimate moves with it, the
  ``3×2`` sensitivity ``B = ∂X̂/∂v``, and report the Schmidt "consider" covariance
  ``P + δ² B Bᵀ``. An update ``X⁺ = X + Ω (z − h)`` of a sighting of age ``k`` (which
  sees ``h + k v``) gives ``B⁺ = (I − Ω H) B + k Ω`` (:func:`drift_sensitivity_step`);
  ``batch``'s is ``C Σₛ Hₛᵀ Wₛ⁻¹ kₛ`` with ``C`` its inverse information
  (:func:`drift_sensitivity_batch`).
- **Residual variance factor** (``--residual-scaling``, on by default): the drift term
  bounds a long track's information, but a drift is *correlated* along the track: the
  sightings of a sliding corner agree with a slightly wrong point, and that point's
  error does not average down with more sightings. What shows it is how far the
  sightings are from the projections of the estimate, against the noise the covariance
  models (:func:`white_residual_sq`; :mod:`~ratkf_cli.estimation.tails`). The covariance
  is scaled by the a-posteriori variance factor ``λ = max(1, Σ εᵀ W⁻¹ ε / (2 n − 3))``
  (:func:`variance_factor`; ``ε`` the residual after the update, ``n`` sightings,
  ``W = σpx² I + J Σ Jᵀ``, plus ``(δ k)² I`` with the consider term on: no drift twice).
  For a filter this is the same as running it with the observation noise scaled by
  ``λ``: the gain ``P Hᵀ (H P Hᵀ + Rz)⁻¹`` does not change when ``P`` and ``Rz`` scale
  together, so the estimates are those of the model and only the covariance (and the
  NIS read against it) reflect the track's own residuals. ``batch`` applies the same
  factor to its inverse information, from the residuals of all sightings at the optimum.
- **Tracker misfit factor** (``--misfit-scaling``, on by default): what neither term above
  sees is a track that follows the wrong thing consistently, e.g. a KLT corner made by two
  surfaces at different depths (a depth edge): the corner slides along the edge, its
  sightings fit one (wrong) point, so its residuals are small. The tracker sees it: the
  patch no longer moves as one piece, so its matching error grows. The tracker reports
  per sighting its *misfit* ``m`` (:attr:`~ratkf_cli.tracking.TrackFrame.misfit`: the KLT
  patch error over the 90th percentile of the patch errors of the same image, so 1 is a
  poorly fitting but ordinary track of that image, whatever the camera's noise and
  contrast); each landmark's covariance is scaled by ``μ = max(1, mean m²)³``
  (:func:`~ratkf_cli.estimation.tails.misfit_factor`), 1 for the ~90 % of tracks that fit
  as well as their image's typical ones. Trackers without a patch error (ORB, SIFT
  descriptor tracks) report no misfit: ``μ = 1``. Like ``λ`` it changes no estimate.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.observation import jacobian_from_projection
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.shared import content_key, shared
from ratkf_cli.geometry.transforms import skew

__all__ = [
    "drift_sensitivity_batch",
    "drift_sensitivity_rows",
    "drift_sensitivity_step",
    "initial_ray_noise",
    "initial_ray_state",
    "pixel_variance",
    "projection_jacobian_rows",
    "variance_factor",
    "white_residual_sq",
    "shared_ray_noise",
    "shared_ray_state",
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


def white_residual_sq(
    z_px: NDArray[np.float64],
    points_w: NDArray[np.float64],
    KR: NDArray[np.float64],
    center_w: NDArray[np.float64],
    pose_cov: NDArray[np.float64] | None,
    pivot_w: NDArray[np.float64],
    pixel_sigma_px: float,
    drift_var_px2: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Squared residual of each sighting against the white part of the noise model.

    ``εᵀ W⁻¹ ε`` with ``ε = z − h(X)`` and ``W = σpx² I + J Σ Jᵀ`` (pixel noise and the pose
    covariance through :func:`~ratkf_cli.estimation.observation.pose_jacobian`; no tracker
    drift term unless ``drift_var_px2``): the residuals a drift-free track shows, ~2 each.

    Args:
        z_px: ``(M, 2)`` undistorted pixels.
        points_w: ``(M, 3)`` estimated world points, m.
        KR: ``(3, 3)`` or ``(M, 3, 3)`` ``K Rᵀ`` of the camera of each sighting, px.
        center_w: ``(3,)`` or ``(M, 3)`` camera centres, m.
        pose_cov: ``(6, 6)`` or ``(M, 6, 6)`` pose covariance, or ``None``.
        pivot_w: ``(3,)`` or ``(M, 3)`` pivots of the rotation perturbation, m.
        pixel_sigma_px: white pixel noise σ, px.
        drift_var_px2: ``(M,)`` tracker drift variance of each sighting, px², or ``None``.

    Returns:
        ``(M,)`` dimensionless; 0 where the point is not in front of the camera or a value
        is not finite (no evidence either way).
    """
    X = np.asarray(points_w, dtype=np.float64)
    M = X.shape[0]
    KR_a = np.asarray(KR, dtype=np.float64)
    d = X - center_w
    ND = d @ KR_a.T if KR_a.ndim == 2 else np.einsum("mij,mj->mi", KR_a, d)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_d = 1.0 / ND[:, 2]
        hu, hv = ND[:, 0] * inv_d, ND[:, 1] * inv_d
        eu = z_px[:, 0] - hu
        ev = z_px[:, 1] - hv
        var = float(pixel_sigma_px) ** 2 + (0.0 if drift_var_px2 is None else drift_var_px2)
        w00: NDArray[np.float64] | float = var
        w11: NDArray[np.float64] | float = var
        w01: NDArray[np.float64] | float = 0.0
        if pose_cov is not None and KR_a.ndim == 2:  # one camera: entry rows over M
            J = _pose_jacobian_one_camera(KR_a, hu, hv, inv_d, X - pivot_w)
        elif pose_cov is not None:
            K3 = KR_a[..., 2, :]
            H = np.empty((M, 2, 3))
            H[:, 0] = (KR_a[..., 0, :] - hu[:, None] * K3) * inv_d[:, None]
            H[:, 1] = (KR_a[..., 1, :] - hv[:, None] * K3) * inv_d[:, None]
            a = X - pivot_w
            J = np.empty((M, 2, 6))
            J[:, :, :3] = -H  # as observation.pose_jacobian, with a pivot per row
            J[:, :, 3] = H[:, :, 1] * a[:, None, 2] - H[:, :, 2] * a[:, None, 1]  # H × a
            J[:, :, 4] = H[:, :, 2] * a[:, None, 0] - H[:, :, 0] * a[:, None, 2]
            J[:, :, 5] = H[:, :, 0] * a[:, None, 1] - H[:, :, 1] * a[:, None, 0]
        if pose_cov is not None:
            C = np.asarray(pose_cov, dtype=np.float64)
            JS = (J.reshape(2 * M, 6) @ C).reshape(M, 2, 6) if C.ndim == 2 else J @ C
            w00 = var + np.einsum("mk,mk->m", JS[:, 0], J[:, 0])
            w11 = var + np.einsum("mk,mk->m", JS[:, 1], J[:, 1])
            w01 = np.einsum("mk,mk->m", JS[:, 0], J[:, 1])
        det = w00 * w11 - w01 * w01
        q = (w11 * eu * eu - 2.0 * w01 * eu * ev + w00 * ev * ev) / det
    return np.where(np.isfinite(q) & (ND[:, 2] > 0) & (q >= 0), q, 0.0)


def _pose_jacobian_one_camera(
    KR: NDArray[np.float64],
    hu: NDArray[np.float64],
    hv: NDArray[np.float64],
    inv_d: NDArray[np.float64],
    a: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``(M, 2, 6)`` pose Jacobian ``[−H, H × a]`` of one camera (``KR`` ``(3, 3)``) at
    projections ``hu``, ``hv`` ``(M,)`` with ``1/D`` ``inv_d`` and lever arms ``a`` ``(M, 3)``:
    the entries of :func:`white_residual_sq`'s stacked form, built as rows over ``M``."""
    K3 = KR[2][:, None]
    Ht = np.empty((2, 3, hu.shape[0]))
    Ht[0] = (KR[0][:, None] - hu * K3) * inv_d
    Ht[1] = (KR[1][:, None] - hv * K3) * inv_d
    at = a.T
    Jt = np.empty((2, 6, hu.shape[0]))
    np.negative(Ht, out=Jt[:, :3])
    Jt[:, 3] = Ht[:, 1] * at[2] - Ht[:, 2] * at[1]  # H × a
    Jt[:, 4] = Ht[:, 2] * at[0] - Ht[:, 0] * at[2]
    Jt[:, 5] = Ht[:, 0] * at[1] - Ht[:, 1] * at[0]
    return np.ascontiguousarray(Jt.transpose(2, 0, 1))


def projection_jacobian_rows(
    KR: NDArray[np.float64], ND: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``∂h/∂X`` of one camera as entry rows ``(2, 3, M)``, px / m: the numbers of
    :func:`~ratkf_cli.estimation.observation.jacobian_from_projection` at ``h = ND[:, :2] / D``.

    Args:
        KR: ``(3, 3)`` ``K Rᵀ``; ``ND``: ``(M, 3)`` ``K Rᵀ (X − t)`` (``D = ND[:, 2]``).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_d = 1.0 / ND[:, 2]
        K3 = KR[2][:, None]
        Hr = np.empty((2, 3, ND.shape[0]))
        Hr[0] = (KR[0][:, None] - (ND[:, 0] * inv_d) * K3) * inv_d
        Hr[1] = (KR[1][:, None] - (ND[:, 1] * inv_d) * K3) * inv_d
    return Hr


def _rows(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(M, a, b)`` stack as contiguous ``(a, b, M)`` entry rows."""
    return np.ascontiguousarray(np.moveaxis(a, 0, -1))


def _mm(A: NDArray[np.float64], B: NDArray[np.float64]) -> NDArray[np.float64]:
    """``A B`` of entry rows ``(a, k, M)`` and ``(k, b, M)``: ``k`` whole-matrix broadcast
    products summed in order (``A[:, 0] B[0] + A[:, 1] B[1] + …``), each over rows of ``M``
    (small matrices: a few long operations beat stacked matmul and per-entry loops)."""
    out = A[:, 0, None, :] * B[None, 0, :, :]
    for n in range(1, A.shape[1]):
        out += A[:, n, None, :] * B[None, n, :, :]
    return out


def drift_sensitivity_step(
    B: NDArray[np.float64],
    P_prior: NDArray[np.float64],
    P_post: NDArray[np.float64],
    H: NDArray[np.float64],
    age: NDArray[np.floating],
) -> NDArray[np.float64]:
    """One update of the drift sensitivity ``B = ∂X̂/∂v``: ``B⁺ = B + Ω (k I − H B)``.

    (That is ``(I − Ω H) B + k Ω``.) The update's gain is recovered from the covariances it
    produced: every method's ``P⁻ − P⁺ = Ω L`` with ``L = H P⁻`` (exact for ``ekf`` /
    ``rational``, to first order for the others), so ``Ω = (P⁻ − P⁺) Lᵀ (L Lᵀ)⁻¹``.

    Args:
        B: ``(M, 3, 2)`` sensitivities before the update, m per (px / image).
        P_prior, P_post: ``(M, 3, 3)`` Cartesian covariances before and after, m².
        H: ``(M, 2, 3)`` projection Jacobian at the prior, px / m.
        age: ``(M,)`` images since the first sighting.

    Returns:
        ``(M, 3, 2)`` ``B⁺``; ``B`` unchanged where a value is not finite.
    """
    return drift_sensitivity_rows(B, P_prior, P_post, _rows(H), age)


def drift_sensitivity_rows(
    B: NDArray[np.float64],
    P_prior: NDArray[np.float64],
    P_post: NDArray[np.float64],
    Hr: NDArray[np.float64],
    age: NDArray[np.floating],
) -> NDArray[np.float64]:
    """:func:`drift_sensitivity_step` with the Jacobian as entry rows ``Hr`` ``(2, 3, M)``
    (``Hr[i, j, m] = H[m, i, j]``, as :func:`projection_jacobian_rows` gives it)."""
    Pr, Br = _rows(P_prior), _rows(B)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        L = _mm(Hr, Pr)  # (2, 3, M)
        Lt = L.transpose(1, 0, 2)
        DLt = _mm(Pr - _rows(P_post), Lt)  # (3, 2, M)
        A = _mm(L, Lt)  # (2, 2, M)
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        Ai = np.empty_like(A)  # (L Lᵀ)⁻¹ = adj / det
        Ai[0, 0], Ai[1, 1] = A[1, 1], A[0, 0]
        np.negative(A[0, 1], out=Ai[0, 1])
        np.negative(A[1, 0], out=Ai[1, 0])
        Ai /= det
        E = _mm(Hr, Br)
        np.negative(E, out=E)  # k I − H B
        k = np.asarray(age, dtype=np.float64)
        E[0, 0] += k
        E[1, 1] += k
        out = _mm(_mm(DLt, Ai), E)
        out += Br
    good: NDArray[np.bool_] = np.asarray(np.isfinite(out).all(axis=(0, 1)))
    return np.where(good[:, None, None], np.moveaxis(out, -1, 0), B)


def drift_sensitivity_batch(
    points_w: NDArray[np.float64],
    covariances: NDArray[np.float64],
    landmark: NDArray[np.intp],
    KR: NDArray[np.float64],
    center_w: NDArray[np.float64],
    obs_inv: NDArray[np.float64],
    age: NDArray[np.floating],
) -> NDArray[np.float64]:
    """Drift sensitivity of least-squares points, ``B = C Σₛ Hₛᵀ Wₛ⁻¹ kₛ``.

    Args:
        points_w: ``(M, 3)`` the points, m; ``covariances``: ``(M, 3, 3)`` their inverse
            information ``C``, m².
        landmark: ``(S,)`` landmark of each sighting; ``KR``: ``(S, 3, 3)`` ``K Rᵀ``;
            ``center_w``: ``(S, 3)`` camera centres, m.
        obs_inv: ``(S, 2, 2)`` the inverse observation noise ``Wₛ⁻¹`` of each sighting,
            1/px².
        age: ``(S,)`` images since the landmark's first sighting.

    Returns:
        ``(M, 3, 2)`` ``B``, m per (px / image).
    """
    X = points_w[landmark]
    ND = np.einsum("sij,sj->si", KR, X - center_w)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_d = 1.0 / ND[:, 2]
        h = ND[:, :2] * inv_d[:, None]
        H = jacobian_from_projection(h, inv_d, KR)
        g = H.transpose(0, 2, 1) @ obs_inv * np.asarray(age, dtype=np.float64)[:, None, None]
    g = np.where(np.isfinite(g), g, 0.0).reshape(-1, 6)
    m = points_w.shape[0]
    G = np.stack([np.bincount(landmark, weights=g[:, j], minlength=m) for j in range(6)], 1)
    return np.asarray(covariances @ G.reshape(m, 3, 2), dtype=np.float64)


def variance_factor(
    residual_sq_sum: NDArray[np.float64], sightings: NDArray[np.integer] | NDArray[np.floating]
) -> NDArray[np.float64]:
    """A-posteriori variance factor ``λ = max(1, Σ εᵀW⁻¹ε / (2 n − 3))`` per landmark.

    Args:
        residual_sq_sum: ``(M,)`` sums of :func:`white_residual_sq` over a landmark's
            sightings.
        sightings: ``(M,)`` the sightings ``n`` (3 unknowns, 2 coordinates each; at least
            1 degree of freedom).

    Returns:
        ``(M,)`` factors ``≥ 1`` that scale the landmark's covariance (never below the
        model's: a fit better than the model says is no evidence with so few residuals).
    """
    dof = np.maximum(2.0 * np.asarray(sightings, dtype=np.float64) - 3.0, 1.0)
    lam = np.asarray(residual_sq_sum, dtype=np.float64) / dof
    return np.where(lam > 1.0, lam, 1.0)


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
        Jp[:, :, 3:] = -skew(x0 - pivot)  # δX₀ = δt − [X₀ − pivot]× δθ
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
