"""Points truth: a CSV or JSON file of known world points, matched to the first rays."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.evaluation.errors import TruthSourceError
from ratkf_cli.evaluation.output_log import CameraTrack
from ratkf_cli.evaluation.truth.common import (
    NO_MATCH,
    OK,
    UNKNOWN_STAMP,
    Sightings,
    TruthPoints,
    truth_points,
)
from ratkf_cli.geometry.camera import CameraModel

__all__ = ["load_points_file", "points_truth"]


def load_points_file(path: Path) -> NDArray[np.float64]:
    """Known world points from a CSV or JSON file.

    CSV: a header row naming columns ``x``, ``y``, ``z`` (any order, case-insensitive, other
    columns ignored, ``#`` lines skipped). JSON: ``[[x, y, z], ...]``, ``[{"x":…, "y":…,
    "z":…}, ...]`` or either under a top-level ``"points"`` key. Metres, world frame of the
    output.

    Returns:
        ``(M, 3)`` points, m.

    Raises:
        TruthSourceError: unreadable, malformed, or no point.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise TruthSourceError(f"{path}: truth file not found") from err
    except (OSError, UnicodeDecodeError) as err:
        raise TruthSourceError(f"{path}: cannot read truth file: {err}") from err
    try:
        if path.suffix.lower() == ".json":
            doc = json.loads(text)
            items = doc.get("points") if isinstance(doc, dict) else doc
            if not isinstance(items, list):
                raise ValueError('expected a list of points or {"points": [...]}')
            rows = [[it["x"], it["y"], it["z"]] if isinstance(it, dict) else it for it in items]
        else:
            lines = [
                ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")
            ]
            reader = csv.reader(lines)
            header = [h.strip().lower() for h in next(reader, [])]
            if not {"x", "y", "z"} <= set(header):
                raise ValueError(f"CSV header must name columns x, y, z, got {header!r}")
            cols = [header.index(c) for c in ("x", "y", "z")]
            rows = [[row[c] for c in cols] for row in reader]
        pts = np.asarray(rows, dtype=np.float64)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, IndexError) as err:
        raise TruthSourceError(f"{path}: malformed points file: {err}") from err
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise TruthSourceError(f"{path}: points file must hold at least one x, y, z point")
    if not np.isfinite(pts).all():
        raise TruthSourceError(f"{path}: points file holds a non-finite coordinate")
    return pts


def points_truth(
    path: Path,
    s: Sightings,
    track: CameraTrack,
    camera: CameraModel,
    *,
    match_radius_m: float = 0.05,
) -> TruthPoints:
    """Truth from known points, each landmark matched to the point nearest its first ray.

    Args:
        path: the CSV or JSON file (:func:`load_points_file`).
        s: the landmarks to score.
        track: the run's camera poses.
        camera: the camera model (first raw pixel → ray).
        match_radius_m: largest perpendicular distance from the ray to the point, m.

    Raises:
        TruthSourceError: see :func:`load_points_file`.
    """
    known = load_points_file(path)
    n = s.ids.size
    rows, exact = track.indices(s.first_stamp_ns)
    pts = np.full((n, 3), np.nan)
    depth = np.full(n, np.nan)
    dist = np.full(n, np.inf)
    if n:
        poses = track.poses(rows)
        dirs = poses.rotation.apply(camera.raw_to_rays(s.first_uv)).reshape(n, 3)
        origins = poses.translation.reshape(n, 3)
        chunk = max(1, 2_000_000 // max(1, known.shape[0]))
        for a in range(0, n, chunk):
            v = known[None, :, :] - origins[a : a + chunk, None, :]  # (n, M, 3)
            t = np.einsum("nmk,nk->nm", v, dirs[a : a + chunk])
            perp2 = np.einsum("nmk,nmk->nm", v, v) - t * t
            perp2 = np.where(t > 0, perp2, np.inf)
            j = np.argmin(perp2, axis=1)
            dist[a : a + chunk] = np.sqrt(np.maximum(perp2[np.arange(j.size), j], 0.0))
            pts[a : a + chunk] = known[j]
        q = poses.inverse().apply(pts).reshape(n, 3)
        depth = q[:, 2]
    reason = np.full(n, OK, dtype=np.int8)
    reason[~(dist <= match_radius_m)] = NO_MATCH
    reason[~exact] = UNKNOWN_STAMP
    detail = (
        f"points truth {path.name} ({known.shape[0]} points), nearest to the first ray within "
        f"{match_radius_m:g} m, run's camera pose"
    )
    return truth_points("points", path, "run", s, pts, depth, reason, detail)
