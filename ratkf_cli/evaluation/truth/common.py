"""What every truth source gives: the landmarks to score and their true points.

A landmark is identified by its first sighting (:class:`Sightings`); a truth source gives
its true world point or the reason it has none (:class:`TruthPoints`, :data:`REASONS`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "INVALID_DEPTH",
    "NO_DEPTH_IMAGE",
    "NO_HIT",
    "NO_MATCH",
    "OK",
    "REASONS",
    "UNKNOWN_STAMP",
    "Sightings",
    "TruthPoints",
    "truth_points",
]

#: Why a landmark has no truth; index = :attr:`TruthPoints.reason` code (0 = has truth).
REASONS = (
    "ok",
    "no_hit",  # the first ray hits no scene surface (scene truth)
    "invalid_depth",  # 0, NaN or inf depth at the pixel, or the pixel is off the depth image
    "no_depth_image",  # no depth image within the time tolerance of the first stamp
    "unknown_stamp",  # the first stamp is not an image stamp of the truth / no camera pose
    "no_match",  # no known point within the match radius of the first ray (points truth)
)
OK, NO_HIT, INVALID_DEPTH, NO_DEPTH_IMAGE, UNKNOWN_STAMP, NO_MATCH = range(len(REASONS))


@dataclass(frozen=True, slots=True, eq=False)
class Sightings:
    """First sightings of the landmarks to score (the union over methods).

    Attributes:
        ids: ``(N,)`` uint64 landmark ids, ascending, unique.
        first_stamp_ns: ``(N,)`` int64 stamp of the first sighting, ns.
        first_uv: ``(N, 2)`` raw pixel ``(u, v)`` of the first sighting, px.
    """

    ids: NDArray[np.uint64]
    first_stamp_ns: NDArray[np.int64]
    first_uv: NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class TruthPoints:
    """True points of the landmarks of a :class:`Sightings`.

    Attributes:
        kind: ``scene``, ``depth`` or ``points``.
        source: the truth file or log.
        camera_pose: ``true`` (simulator pose) or ``run`` (``/ratkf/camera_pose``): the pose
            that places the truth in the world.
        ids: ``(N,)`` uint64 landmark ids (as the sightings).
        points_w: ``(N, 3)`` true points, world frame, m (NaN without truth).
        depth_m: ``(N,)`` depth of the true point along the first camera's optical axis, m
            (NaN without truth).
        reason: ``(N,)`` int8 index into :data:`REASONS` (0 = has truth).
        detail: one line on how the truth was obtained (topic, encoding, interpolation …).
    """

    kind: str
    source: str
    camera_pose: str
    ids: NDArray[np.uint64]
    points_w: NDArray[np.float64]
    depth_m: NDArray[np.float64]
    reason: NDArray[np.int8]
    detail: str

    @property
    def valid(self) -> NDArray[np.bool_]:
        """``(N,)`` landmarks with a true point."""
        out: NDArray[np.bool_] = self.reason == OK
        return out


def truth_points(
    kind: str,
    source: Path,
    pose: str,
    s: Sightings,
    pts: NDArray[np.float64],
    depth: NDArray[np.float64],
    reason: NDArray[np.int8],
    detail: str,
) -> TruthPoints:
    """The :class:`TruthPoints` of a source: ``pts`` ``(N, 3)`` world points, m, and
    ``depth`` ``(N,)``, m, set to NaN where ``reason`` (``(N,)`` codes) is not :data:`OK`."""
    bad = reason != OK
    pts = np.where(bad[:, None], np.nan, pts)
    depth = np.where(bad, np.nan, depth)
    return TruthPoints(kind, str(source), pose, s.ids, pts, depth, reason, detail)
