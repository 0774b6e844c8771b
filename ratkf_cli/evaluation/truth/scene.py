"""Scene truth: the ``<log>.truth.json`` of ``ratkf simulate`` (ray cast of the first pixel)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import RatkfError
from ratkf_cli.evaluation.errors import TruthSourceError
from ratkf_cli.evaluation.output_log import CameraTrack
from ratkf_cli.evaluation.truth.common import (
    DEPTH_EDGE,
    EDGE_JUMP,
    EDGE_RADIUS_PX,
    NO_HIT,
    OK,
    UNKNOWN_STAMP,
    Sightings,
    TruthPoints,
    depth_edges,
    edge_detail,
    support_offsets,
    truth_points,
)

__all__ = ["scene_truth"]


def scene_truth(
    path: Path,
    s: Sightings,
    track: CameraTrack | None = None,
    pose: str = "true",
    *,
    edge_radius_px: int = EDGE_RADIUS_PX,
    edge_jump: float = EDGE_JUMP,
) -> TruthPoints:
    """Truth from a ``ratkf simulate`` truth file (ray cast from the true camera pose).

    Args:
        path: the ``.truth.json``.
        s: the landmarks to score.
        track: the run's camera poses (needed for ``pose="run"``).
        pose: ``true`` places the truth with the simulator's camera pose; ``run`` keeps the
            true point in the first camera (depth × ray) and places it with the run's camera
            pose, exactly as :func:`depth_truth` does (to compare the two like with like).
        edge_radius_px: half side of the support cast around each first pixel, px (0: no
            depth-edge test); a landmark whose support straddles a depth discontinuity
            (:func:`~ratkf_cli.evaluation.truth.common.depth_edges`) gets ``depth_edge``.
        edge_jump: relative depth jump between adjacent support pixels of an edge.

    Raises:
        TruthSourceError: unreadable file, or none of the first stamps is an image stamp of it.
    """
    from ratkf_cli.simulate.truth import SceneTruth

    try:
        truth = SceneTruth.load(path)
    except RatkfError as err:
        raise TruthSourceError(str(err)) from err
    n = s.ids.size
    known = np.isin(s.first_stamp_ns, truth.image_stamps_ns)
    if n and not known.any():
        raise TruthSourceError(
            f"{path}: none of the {n} first-sighting stamps is an image stamp of this truth "
            f"(first {int(s.first_stamp_ns[0])} ns): is it the truth of another log?"
        )
    pts = np.full((n, 3), np.nan)
    depth = np.full(n, np.nan)
    if known.any():
        pts[known] = truth.true_points(s.first_stamp_ns[known], s.first_uv[known])
        depth[known] = truth.true_depths(s.first_stamp_ns[known], s.first_uv[known])
    reason = np.where(known, OK, UNKNOWN_STAMP).astype(np.int8)
    miss = known & ~(np.isfinite(depth) & np.isfinite(pts).all(axis=1))
    reason[miss] = NO_HIT
    if edge_radius_px > 0:
        reason[_edges(truth, s, reason == OK, edge_radius_px, edge_jump)] = DEPTH_EDGE
    if pose == "run":
        if track is None:
            raise TruthSourceError(f"{path}: the run's camera poses are needed for pose 'run'")
        rows, exact = track.indices(s.first_stamp_ns)
        rays = truth.camera.raw_to_rays(s.first_uv)
        q = rays * (np.nan_to_num(depth, posinf=0.0) / rays[:, 2])[:, None]
        pts = track.poses(rows).apply(q).reshape(n, 3)
        reason[(reason == OK) & ~exact] = UNKNOWN_STAMP
    elif pose != "true":
        raise TruthSourceError(f"unknown truth camera pose {pose!r} (true or run)")
    where = "the true camera pose" if pose == "true" else "the run's camera pose"
    detail = f"scene truth {path.name}: ray cast of the first raw pixel, placed with {where}"
    detail += edge_detail(edge_radius_px, edge_jump)
    return truth_points("scene", path, pose, s, pts, depth, reason, detail)


def _edges(
    truth: Any, s: Sightings, rows: NDArray[np.bool_], radius_px: int, jump: float
) -> NDArray[np.bool_]:
    """``(N,)`` landmarks among ``rows`` whose support, cast through the true camera at the
    first stamp, straddles a depth edge."""
    out = np.zeros(s.ids.size, dtype=bool)
    idx = np.flatnonzero(rows)
    if idx.size == 0:
        return out
    off = support_offsets(radius_px)  # (S·S, 2)
    side = 2 * radius_px + 1
    chunk = max(1, 200_000 // off.shape[0])  # rays cast at once
    for a in range(0, idx.size, chunk):
        k = idx[a : a + chunk]
        uv = (s.first_uv[k, None, :] + off[None]).reshape(-1, 2)
        stamps = np.repeat(s.first_stamp_ns[k], off.shape[0])
        z = truth.true_depths(stamps, uv).reshape(k.size, side, side)
        out[k] = depth_edges(z, jump)
    return out
