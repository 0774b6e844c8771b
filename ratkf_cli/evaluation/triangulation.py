"""Multi-view triangulation of tracks with known camera poses: the offline reference.

Given every sighting of a track (undistorted pixel and camera pose of each image), the
point minimising the reprojection error over all views is what any estimator could at
best find from the same sightings with those poses (the ``batch`` method's solver,
:func:`ratkf_cli.estimation.offline.solve_landmarks`). With ground-truth poses (a TUM
folder's ``groundtruth.txt``, a simulation's true poses) it scores the filters on real
images, where no true landmark position exists. Collect the sightings of a run with
:class:`SightingLog` (``ratkf_cli.pipeline.run``'s ``on_tracks`` callback).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.offline import (
    REASON_CONVERGED,
    Cameras,
    Sightings,
    solve_landmarks,
)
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


def _parallax_deg(rays: NDArray[np.float64], track: NDArray[np.intp], n: int) -> NDArray:
    """``(n,)`` largest angle between two unit ``rays`` ``(S, 3)`` of each track, degrees."""
    counts = np.bincount(track, minlength=n)
    slot = np.arange(track.size) - np.repeat(np.cumsum(counts) - counts, counts)
    padded = np.full((n, max(int(counts.max(initial=1)), 1), 3), np.nan)
    padded[track, slot] = rays
    with np.errstate(invalid="ignore"):
        cosines = np.einsum("tvi,twi->tvw", padded, padded)
    return np.degrees(np.arccos(np.clip(np.nanmin(cosines, axis=(1, 2)), -1.0, 1.0)))


def triangulate(
    log: SightingLog,
    K: NDArray[np.float64],
    min_views: int = 2,
    min_parallax_deg: float = 1.0,
) -> Triangulated:
    """Triangulate every track with at least ``min_views`` sightings and enough parallax.

    The offline reference's solver (:func:`ratkf_cli.estimation.offline.solve_landmarks`)
    with 1 px² white pixel noise and exact poses: the least-squares reprojection optimum.

    Args:
        log: the sightings and camera poses.
        K: ``(3, 3)`` camera matrix of the undistorted pixels.
        min_views: fewest sightings of a track to triangulate it.
        min_parallax_deg: smallest angle between two viewing rays of the track, degrees
            (below, depth is unobservable: the track is left out).

    Returns:
        The tracks the solver converged on (in front of every camera that saw them, depth
        determined: a point 4 km away seen over 0.6 m is left out even with no parallax
        line).
    """
    ids = np.fromiter(log.sightings, dtype=np.uint64, count=len(log.sightings))
    seen = [log.sightings[int(i)] for i in ids]
    track = np.repeat(np.arange(ids.size), [len(v) for v in seen])
    camera = np.array([i for v in seen for i, _ in v], dtype=np.intp)
    px = np.array([uv for v in seen for _, uv in v], dtype=np.float64).reshape(-1, 2)
    rot = np.array([p[0] for p in log.poses]).reshape(-1, 3, 3)
    ctr = np.array([p[1] for p in log.poses]).reshape(-1, 3)
    rays = np.einsum("sij,sj->si", rot[camera], np.c_[px, np.ones(len(px))] @ np.linalg.inv(K).T)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    first = np.searchsorted(track, np.arange(ids.size))
    cameras = Cameras(K @ np.transpose(rot, (0, 2, 1)), ctr, None, ctr)
    sol = solve_landmarks(
        ids.size,
        Sightings(track, camera, px, np.ones(len(px))),
        cameras,
        ctr[camera[first]] + rays[first],  # 1 m along the first ray where the DLT fails
        np.zeros((ids.size, 3, 3)),
        max_relative_depth_sigma=np.inf,
    )
    parallax = _parallax_deg(rays, track, ids.size)
    keep = (
        (sol.sightings >= min_views)
        & (parallax >= min_parallax_deg)
        & (sol.reason == REASON_CONVERGED)
    )
    X = sol.positions_xyz
    r_cw = np.transpose(rot[camera], (0, 2, 1))
    uvw = np.einsum("ij,sjk,sk->si", K, r_cw, X[track] - ctr[camera])
    sq = np.sum((px - uvw[:, :2] / uvw[:, 2:3]) ** 2, axis=1)
    rms = np.sqrt(np.bincount(track, sq, minlength=ids.size) / np.maximum(sol.sightings, 1))
    depth = np.einsum("si,si->s", rot[camera[first]][:, :, 2], X - ctr[camera[first]])
    return Triangulated(
        ids=ids[keep],
        points_w=X[keep],
        depth_m=depth[keep],
        rms_px=rms[keep],
        views=sol.sightings[keep],
        parallax_deg=parallax[keep],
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
