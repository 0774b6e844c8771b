"""Multi-view triangulation of tracks with known camera poses: the offline reference.

Given every sighting of a track (undistorted pixel and camera pose of each image), the
point minimising the reprojection error over all views (a linear DLT solution refined
by Gauss-Newton) is what any estimator could at best find from the same sightings with
those poses. With ground-truth poses (a TUM folder's ``groundtruth.txt``, a simulation's
true poses) it scores the filters on real images, where no true landmark position exists.
Collect the sightings of a run with :class:`SightingLog` (``ratkf_cli.pipeline.run``'s
``on_tracks`` callback).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.tracking.klt import TrackFrame

__all__ = ["ReferenceScore", "SightingLog", "Triangulated", "score_against", "triangulate"]


class SightingLog:
    """Every sighting of every track of a run, as ``on_tracks`` callback.

    Attributes:
        poses: ``(R_wc (3, 3), c_w (3,))`` of each processed image, in order.
        sightings: per track id, ``(image index, undistorted pixel (2,))`` in image order.
    """

    def __init__(self) -> None:
        self.poses: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
        self.sightings: dict[int, list[tuple[int, NDArray[np.float64]]]] = defaultdict(list)

    def __call__(self, pose: CameraPose, tracks: TrackFrame) -> None:
        """Record one image (the ``on_tracks`` signature)."""
        index = len(self.poses)
        self.poses.append((pose.rotation_wc.copy(), pose.center_w.copy()))
        for track_id, px in zip(tracks.ids, tracks.undistorted_px, strict=True):
            self.sightings[int(track_id)].append((index, px.astype(np.float64)))

    def lengths(self) -> NDArray[np.int64]:
        """``(T,)`` images each track was seen in."""
        return np.array([len(v) for v in self.sightings.values()], dtype=np.int64)


@dataclass(frozen=True, slots=True, eq=False)
class Triangulated:
    """Triangulated tracks.

    Attributes:
        ids: ``(N,)`` uint64 track ids.
        points_w: ``(N, 3)`` world points, m.
        depth_m: ``(N,)`` depth along the first sighting's optical axis, m.
        rms_px: ``(N,)`` RMS reprojection error over the sightings, px.
        views: ``(N,)`` sightings used.
        parallax_deg: ``(N,)`` largest angle between two viewing rays, degrees.
    """

    ids: NDArray[np.uint64]
    points_w: NDArray[np.float64]
    depth_m: NDArray[np.float64]
    rms_px: NDArray[np.float64]
    views: NDArray[np.int64]
    parallax_deg: NDArray[np.float64]


def _project(
    R_cw: NDArray, c: NDArray, K: NDArray, X: NDArray
) -> tuple[NDArray, NDArray]:  # fmt: skip
    """Pixels ``(V, 2)`` and camera-frame points ``(V, 3)`` of ``X`` in ``V`` cameras."""
    Xc = np.einsum("vij,vj->vi", R_cw, X[None, :] - c)
    uv = Xc @ K.T
    return uv[:, :2] / uv[:, 2:3], Xc


def _one(
    R_wc: NDArray, c: NDArray, K: NDArray, px: NDArray, iterations: int
) -> tuple[NDArray, float]:  # fmt: skip
    """One track: DLT then Gauss-Newton on the reprojection error; point and RMS px."""
    R_cw = np.transpose(R_wc, (0, 2, 1))
    P = K[None] @ np.concatenate([R_cw, -(R_cw @ c[:, :, None])], axis=2)  # (V, 3, 4)
    A = np.concatenate([px[:, 0:1] * P[:, 2] - P[:, 0], px[:, 1:2] * P[:, 2] - P[:, 1]])
    _, _, vt = np.linalg.svd(A)
    h = vt[-1]
    X = h[:3] / h[3] if abs(h[3]) > 1e-12 else np.full(3, np.nan)
    fx, fy = K[0, 0], K[1, 1]
    for _ in range(iterations):
        if not np.isfinite(X).all():
            break
        uv, Xc = _project(R_cw, c, K, X)
        z = Xc[:, 2:3]
        if (z <= 0).any():
            break
        # d(u, v)/d(Xc) times d(Xc)/dX = R_cw
        J_c = np.zeros((len(z), 2, 3))
        J_c[:, 0, 0] = fx / z[:, 0]
        J_c[:, 0, 2] = -fx * Xc[:, 0] / z[:, 0] ** 2
        J_c[:, 1, 1] = fy / z[:, 0]
        J_c[:, 1, 2] = -fy * Xc[:, 1] / z[:, 0] ** 2
        J = (J_c @ R_cw).reshape(-1, 3)
        r = (px - uv).reshape(-1)
        step, *_ = np.linalg.lstsq(J, r, rcond=None)
        X = X + step
        if np.linalg.norm(step) < 1e-9:
            break
    uv, Xc = _project(R_cw, c, K, X)
    if (Xc[:, 2] <= 0).any():
        return np.full(3, np.nan), float("inf")
    return X, float(np.sqrt(np.mean(np.sum((px - uv) ** 2, axis=1))))


def triangulate(
    log: SightingLog,
    K: NDArray[np.float64],
    min_views: int = 2,
    min_parallax_deg: float = 1.0,
    iterations: int = 10,
) -> Triangulated:
    """Triangulate every track with at least ``min_views`` sightings and enough parallax.

    Args:
        log: the sightings and camera poses.
        K: ``(3, 3)`` camera matrix of the undistorted pixels.
        min_views: fewest sightings of a track to triangulate it.
        min_parallax_deg: smallest angle between two viewing rays of the track, degrees
            (below, depth is unobservable: the track is left out).
        iterations: Gauss-Newton steps after the DLT solution.

    Returns:
        The triangulated tracks in front of every camera (points behind one are left out).
    """
    Kinv = np.linalg.inv(K)
    rot = np.array([p[0] for p in log.poses]).reshape(-1, 3, 3)
    ctr = np.array([p[1] for p in log.poses]).reshape(-1, 3)
    out: dict[str, list] = defaultdict(list)
    for track_id, seen in log.sightings.items():
        if len(seen) < min_views:
            continue
        idx = np.array([i for i, _ in seen])
        px = np.array([uv for _, uv in seen])
        rays = np.einsum("vij,vj->vi", rot[idx], np.c_[px, np.ones(len(px))] @ Kinv.T)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        cosines = np.clip(rays @ rays.T, -1.0, 1.0)
        parallax = float(np.degrees(np.arccos(cosines.min())))
        if parallax < min_parallax_deg:
            continue
        X, rms = _one(rot[idx], ctr[idx], K, px, iterations)
        if not np.isfinite(X).all():
            continue
        out["ids"].append(track_id)
        out["points"].append(X)
        out["depth"].append(float(rot[idx[0]][:, 2] @ (X - ctr[idx[0]])))
        out["rms"].append(rms)
        out["views"].append(len(seen))
        out["parallax"].append(parallax)
    return Triangulated(
        ids=np.asarray(out["ids"], dtype=np.uint64),
        points_w=np.asarray(out["points"], dtype=np.float64).reshape(-1, 3),
        depth_m=np.asarray(out["depth"], dtype=np.float64),
        rms_px=np.asarray(out["rms"], dtype=np.float64),
        views=np.asarray(out["views"], dtype=np.int64),
        parallax_deg=np.asarray(out["parallax"], dtype=np.float64),
    )


@dataclass(frozen=True, slots=True)
class ReferenceScore:
    """One method's landmarks against the triangulation (landmarks seen often enough).

    Attributes:
        landmarks: landmarks of the final map.
        seen_enough: those seen in at least ``min_sightings`` images.
        scored: of those, the ones the triangulation has (enough parallax, in front).
        diverged: landmarks with ``STATUS_DIVERGED`` in the final map.
        median_rel: median ``|estimate - triangulated| / depth`` over the scored (NaN: none).
        p90_rel: its 90th percentile.
    """

    landmarks: int
    seen_enough: int
    scored: int
    diverged: int
    median_rel: float
    p90_rel: float


def score_against(
    ids: NDArray[np.uint64],
    positions: NDArray[np.float64],
    sightings: NDArray[np.integer],
    diverged: NDArray[np.bool_],
    reference: Triangulated,
    min_sightings: int = 4,
) -> ReferenceScore:
    """Score a final map (``ids`` ``(N,)``, ``positions`` ``(N, 3)`` m, ``sightings``
    ``(N,)``, ``diverged`` ``(N,)``) against the triangulation of the same tracks."""
    enough = sightings >= min_sightings
    _, mine, theirs = np.intersect1d(ids[enough], reference.ids, return_indices=True)
    est = positions[enough][mine]
    ref = reference.points_w[theirs]
    rel = np.linalg.norm(est - ref, axis=1) / np.abs(reference.depth_m[theirs])
    return ReferenceScore(
        landmarks=int(ids.size),
        seen_enough=int(enough.sum()),
        scored=int(rel.size),
        diverged=int(diverged.sum()),
        median_rel=float(np.median(rel)) if rel.size else float("nan"),
        p90_rel=float(np.percentile(rel, 90)) if rel.size else float("nan"),
    )
