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
    "DEPTH_EDGE",
    "EDGE_JUMP",
    "EDGE_RADIUS_PX",
    "INVALID_DEPTH",
    "NO_DEPTH_IMAGE",
    "NO_HIT",
    "NO_MATCH",
    "OK",
    "REASONS",
    "UNKNOWN_STAMP",
    "Sightings",
    "TruthPoints",
    "depth_edges",
    "edge_detail",
    "support_offsets",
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
    "depth_edge",  # the corner's support straddles a depth discontinuity (no single point)
)
OK, NO_HIT, INVALID_DEPTH, NO_DEPTH_IMAGE, UNKNOWN_STAMP, NO_MATCH, DEPTH_EDGE = range(len(REASONS))

#: Half side of a landmark's support around its first pixel, px: the KLT tracker's corners
#: come from ``cv2.goodFeaturesToTrack`` with ``blockSize=7`` (the structure tensor of a
#: 7×7 block locates the corner), so the image content within ±3 px defines the point a
#: track starts from (``--edge-radius``).
EDGE_RADIUS_PX = 3

#: Relative depth jump between two adjacent pixels of the support that makes it a depth
#: discontinuity (``--edge-jump``). A plane changes depth between adjacent pixels by about
#: ``tan(incidence) / f`` of the depth (f the focal length in px, 0.2 % at 45° and
#: f = 500 px), so 10 % is reached only beyond ~89° incidence, while the two surfaces of an
#: occluding edge that differ by more than 10 % of depth are several times the ~1-3 %
#: errors being scored: the corner there is an occlusion junction that slides along the
#: edge as the camera moves, and no one point is its truth.
EDGE_JUMP = 0.1


def support_offsets(radius_px: int) -> NDArray[np.float64]:
    """``(S·S, 2)`` pixel offsets ``(du, dv)`` of the ``S × S`` support (``S = 2 r + 1``),
    row-major (``dv`` outer), px."""
    r = np.arange(-radius_px, radius_px + 1, dtype=np.float64)
    dv, du = np.meshgrid(r, r, indexing="ij")
    return np.column_stack([du.ravel(), dv.ravel()])


def edge_detail(radius_px: int, jump: float) -> str:
    """The depth-edge test's part of a truth's ``detail`` line ("" when it is off)."""
    return f"; depth edges: ±{radius_px} px, jump > {jump:g}" if radius_px > 0 else ""


def depth_edges(depth: NDArray[np.float64], jump: float) -> NDArray[np.bool_]:
    """Supports that straddle a depth discontinuity.

    Args:
        depth: ``(N, S, S)`` depths of each landmark's support (rows ``v``, columns ``u``),
            m; NaN where unknown (invalid depth pixel: no evidence), inf where the ray
            hits nothing (a surface next to nothing is an edge).
        jump: relative depth difference between two horizontally or vertically adjacent
            samples, over the nearer one, above which they are two surfaces.

    Returns:
        ``(N,)`` True where some adjacent pair jumps by more than ``jump``.
    """
    d = np.asarray(depth, dtype=np.float64)
    out = np.zeros(d.shape[0], dtype=bool)
    with np.errstate(invalid="ignore"):
        for a, b in ((d[:, :, 1:], d[:, :, :-1]), (d[:, 1:, :], d[:, :-1, :])):
            near = np.minimum(a, b)
            big = np.abs(a - b) > jump * near  # False where either is NaN (inf - inf: NaN)
            out |= big.any(axis=(1, 2))
    return out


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
