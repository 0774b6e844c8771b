"""Scene truth: the ``<log>.truth.json`` of ``ratkf simulate`` (ray cast of the first pixel)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ratkf_cli.errors import RatkfError
from ratkf_cli.evaluation.errors import TruthSourceError
from ratkf_cli.evaluation.output_log import CameraTrack
from ratkf_cli.evaluation.truth.common import (
    NO_HIT,
    OK,
    UNKNOWN_STAMP,
    Sightings,
    TruthPoints,
    truth_points,
)

__all__ = ["scene_truth"]


def scene_truth(
    path: Path, s: Sightings, track: CameraTrack | None = None, pose: str = "true"
) -> TruthPoints:
    """Truth from a ``ratkf simulate`` truth file (ray cast from the true camera pose).

    Args:
        path: the ``.truth.json``.
        s: the landmarks to score.
        track: the run's camera poses (needed for ``pose="run"``).
        pose: ``true`` places the truth with the simulator's camera pose; ``run`` keeps the
            true point in the first camera (depth × ray) and places it with the run's camera
            pose, exactly as :func:`depth_truth` does (to compare the two like with like).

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
    return truth_points("scene", path, pose, s, pts, depth, reason, detail)
