"""Ground-truth sources for landmark scoring: each gives every landmark's true world point.

A landmark is identified by its first sighting: the image stamp and the raw (distorted) pixel
``(first_u, first_v)`` at which the track was born. The true point is the scene point that
pixel sees. Three sources:

- **scene** (:func:`scene_truth`): the ``<log>.truth.json`` of ``ratkf simulate``. The ray of
  the first raw pixel through the *true* camera pose is cast against the scene rectangles
  (:meth:`ratkf_cli.simulate.SceneTruth.true_points`). Camera pose: ``"true"``.
- **depth** (:func:`depth_truth`): a depth image topic of a log (RGB-D, REP 118: ``16UC1``
  millimetres or ``32FC1`` metres, depth along the optical axis, 0 or NaN = no return),
  registered to the camera (same pixel grid and CameraInfo) unless the depth topic has its
  own CameraInfo in its namespace, which must then share the camera's optical frame. The
  depth at the first raw pixel (nearest pixel by default; bilinear on request, used only when
  all four neighbours are valid) times the unit-depth ray of that pixel (undistorted with the
  camera's CameraInfo) is placed in the world with the *run's* camera pose at the first stamp
  (``/ratkf/camera_pose``). Camera pose: ``"run"``: the truth is exact relative to the first
  camera, so the odometry error at the first sighting is not counted as landmark error (the
  filter cannot see it), while pose errors at later sightings are. This is the only choice on
  real data (no true pose exists) and it makes the depth truth agree with the scene truth to
  the odometry noise at one image (5 mm / 0.1° on the bundled corridor, about 0.2 % of depth).
- **points** (:func:`points_truth`): a CSV or JSON file of known world points, matched to each
  landmark by the smallest distance to its first viewing ray (run's camera pose, the camera
  model of the output's copied CameraInfo or of the run's input log), within
  ``match_radius_m``. Camera pose: ``"run"``.

Landmarks without truth are not scored; the reason is kept per landmark (:data:`REASONS`).
"""

from __future__ import annotations

import csv
import json
import posixpath
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import RatkfError
from ratkf_cli.evaluation.errors import TruthSourceError
from ratkf_cli.evaluation.output_log import CameraTrack
from ratkf_cli.geometry.camera import CameraModel

__all__ = [
    "DEPTH_ENCODINGS",
    "REASONS",
    "Sightings",
    "TruthPoints",
    "camera_model_from_log",
    "depth_truth",
    "load_points_file",
    "points_truth",
    "scene_truth",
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
_OK, _NO_HIT, _INVALID, _NO_IMAGE, _UNKNOWN, _NO_MATCH = range(len(REASONS))

#: Depth encodings understood and their scale to metres.
DEPTH_ENCODINGS = {"16UC1": 1e-3, "mono16": 1e-3, "32FC1": 1.0}
_IMAGE = "sensor_msgs/msg/Image"
_COMPRESSED = "sensor_msgs/msg/CompressedImage"
_INFO = "sensor_msgs/msg/CameraInfo"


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
        out: NDArray[np.bool_] = self.reason == _OK
        return out


def _result(
    kind: str,
    source: Path,
    pose: str,
    s: Sightings,
    pts: NDArray[np.float64],
    depth: NDArray[np.float64],
    reason: NDArray[np.int8],
    detail: str,
) -> TruthPoints:
    bad = reason != _OK
    pts = np.where(bad[:, None], np.nan, pts)
    depth = np.where(bad, np.nan, depth)
    return TruthPoints(kind, str(source), pose, s.ids, pts, depth, reason, detail)


# ----------------------------------------------------------------------------- scene truth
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
    reason = np.where(known, _OK, _UNKNOWN).astype(np.int8)
    miss = known & ~(np.isfinite(depth) & np.isfinite(pts).all(axis=1))
    reason[miss] = _NO_HIT
    if pose == "run":
        if track is None:
            raise TruthSourceError(f"{path}: the run's camera poses are needed for pose 'run'")
        rows, exact = track.indices(s.first_stamp_ns)
        rays = truth.camera.raw_to_rays(s.first_uv)
        q = rays * (np.nan_to_num(depth, posinf=0.0) / rays[:, 2])[:, None]
        pts = track.poses(rows).apply(q).reshape(n, 3)
        reason[(reason == _OK) & ~exact] = _UNKNOWN
    elif pose != "true":
        raise TruthSourceError(f"unknown truth camera pose {pose!r} (true or run)")
    where = "the true camera pose" if pose == "true" else "the run's camera pose"
    detail = f"scene truth {path.name}: ray cast of the first raw pixel, placed with {where}"
    return _result("scene", path, pose, s, pts, depth, reason, detail)


# ----------------------------------------------------------------------------- log helpers
def _nearest_info(topic: str, infos: list[str]) -> str | None:
    """The CameraInfo topic of the deepest namespace containing ``topic``."""
    best, best_len = None, -1
    for info in infos:
        ns = posixpath.dirname(info).rstrip("/") + "/"
        if topic.startswith(ns) and len(ns) > best_len:
            best, best_len = info, len(ns)
    if best is None and len(infos) == 1:
        return infos[0]
    return best


def _colour_topic(path: Path, images: list[str], camera_topic: str | None) -> str:
    if camera_topic is not None:
        return camera_topic
    if len(images) != 1:
        raise TruthSourceError(
            f"{path}: cannot tell the camera topic among {', '.join(images) or 'no images'} "
            "(the run's --camera-topic is not recorded)"
        )
    return images[0]


def camera_model_from_log(path: Path, camera_topic: str | None = None) -> CameraModel:
    """The camera model of a log: the first CameraInfo of the camera's namespace.

    Raises:
        TruthSourceError: unreadable log, no camera or no CameraInfo.
    """
    from ratkf_cli.logio import adapters
    from ratkf_cli.logio.reader import open_log

    try:
        with open_log(path) as log:
            topics = [t for t in log.topics() if t.count > 0 and not t.topic.startswith("/ratkf/")]
            images = [t.topic for t in topics if t.msgtype in (_IMAGE, _COMPRESSED)]
            images = [t for t in images if "depth" not in t.lower()]
            infos = [t.topic for t in topics if t.msgtype == _INFO]
            info = _nearest_info(_colour_topic(path, images, camera_topic), infos)
            if info is None:
                raise TruthSourceError(f"{path}: no CameraInfo topic for the camera")
            for raw in log.messages([info]):
                return adapters.camera_model_from_info(log.decode(raw))
    except TruthSourceError:
        raise
    except RatkfError as err:
        raise TruthSourceError(f"{path}: {err}") from err
    raise TruthSourceError(f"{path}: CameraInfo topic {info} has no message")


# ----------------------------------------------------------------------------- depth truth
def _sample(
    depth: NDArray[np.float64], uv: NDArray[np.float64], interpolation: str
) -> NDArray[np.float64]:
    """Depth at pixels ``uv`` ``(K, 2)`` of an ``(H, W)`` metre image; NaN where invalid."""
    h, w = depth.shape
    d = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
    if interpolation == "nearest":
        c = np.rint(uv[:, 0]).astype(np.int64)
        r = np.rint(uv[:, 1]).astype(np.int64)
        inside = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        out = np.full(uv.shape[0], np.nan)
        out[inside] = d[r[inside], c[inside]]
        return out
    c0 = np.floor(uv[:, 0]).astype(np.int64)
    r0 = np.floor(uv[:, 1]).astype(np.int64)
    fc, fr = uv[:, 0] - c0, uv[:, 1] - r0
    inside = (c0 >= 0) & (c0 + 1 < w) & (r0 >= 0) & (r0 + 1 < h)
    out = np.full(uv.shape[0], np.nan)
    ci, ri, a, b = c0[inside], r0[inside], fc[inside], fr[inside]
    out[inside] = (
        d[ri, ci] * (1 - a) * (1 - b)
        + d[ri, ci + 1] * a * (1 - b)
        + d[ri + 1, ci] * (1 - a) * b
        + d[ri + 1, ci + 1] * a * b
    )  # NaN if any neighbour is invalid
    return out


def _depth_metres(msg: Any, where: str) -> NDArray[np.float64]:
    from rosbags.image import ImageError, message_to_cvimage

    enc = str(msg.encoding)
    if enc not in DEPTH_ENCODINGS:
        raise TruthSourceError(
            f"{where}: depth encoding {enc!r} not supported (known: {', '.join(DEPTH_ENCODINGS)})"
        )
    expected = int(msg.height) * int(msg.step)
    if len(msg.data) != expected:
        raise TruthSourceError(
            f"{where}: depth image has {len(msg.data)} bytes, expected {msg.height}*{msg.step}"
        )
    try:
        img = np.asarray(message_to_cvimage(msg))
    except (ImageError, ValueError) as err:
        raise TruthSourceError(f"{where}: cannot decode the depth image: {err}") from err
    return img.astype(np.float64) * DEPTH_ENCODINGS[enc]


def depth_truth(
    path: Path,
    s: Sightings,
    track: CameraTrack,
    *,
    depth_topic: str | None = None,
    camera_topic: str | None = None,
    max_dt_ns: int = 5_000_000,
    interpolation: str = "nearest",
    camera: CameraModel | None = None,
) -> TruthPoints:
    """Truth from a depth image topic of a log, streamed once.

    Args:
        path: the log holding the depth images (it may be the run's input log).
        s: the landmarks to score.
        track: the run's camera poses (``/ratkf/camera_pose``), used to place the truth.
        depth_topic: the depth topic (``--truth-depth-topic``); found when there is exactly
            one ``sensor_msgs/msg/Image`` topic with ``depth`` in its name.
        camera_topic: the run's camera topic when known (chooses the camera's CameraInfo).
        max_dt_ns: largest gap between a first stamp and a depth image stamp, ns (the
            nearest depth image within it is used).
        interpolation: ``nearest`` (default: never mixes depths across an edge) or
            ``bilinear``.
        camera: the camera model when the log has no CameraInfo for the camera (a TUM
            folder whose name names no calibration); the log's CameraInfo wins.

    Raises:
        TruthSourceError: no or several depth topics, no CameraInfo, unsupported encoding,
            an unregistered depth camera, or no depth image near any first stamp.
    """
    from ratkf_cli.logio import adapters
    from ratkf_cli.logio.reader import open_log

    if interpolation not in ("nearest", "bilinear"):
        raise TruthSourceError(f"unknown depth interpolation {interpolation!r}")
    n = s.ids.size
    try:
        with open_log(path) as log:
            topics = [t for t in log.topics() if t.count > 0 and not t.topic.startswith("/ratkf/")]
            raw_images = [t.topic for t in topics if t.msgtype == _IMAGE]
            infos = [t.topic for t in topics if t.msgtype == _INFO]
            if depth_topic is None:
                cands = [t for t in raw_images if "depth" in t.lower()]
                if not cands:
                    sidecar = path.with_name(path.name + ".truth.json")
                    hint = (
                        f"; use --truth {sidecar} for the simulator's scene truth"
                        if sidecar.exists()
                        else ""
                    )
                    raise TruthSourceError(
                        f"{path}: no depth image topic (a sensor_msgs/msg/Image topic named "
                        f"like /camera/depth/image_raw; image topics: "
                        f"{', '.join(raw_images) or 'none'}){hint}"
                    )
                if len(cands) > 1:
                    raise TruthSourceError(
                        f"{path}: several depth topics ({', '.join(cands)}); choose one with "
                        "--truth-depth-topic"
                    )
                depth_topic = cands[0]
            elif depth_topic not in raw_images:
                raise TruthSourceError(
                    f"{path}: --truth-depth-topic {depth_topic!r} is not a sensor_msgs/msg/Image "
                    f"topic of the log (Image topics: {', '.join(raw_images) or 'none'})"
                )
            colours = [
                t.topic
                for t in topics
                if t.msgtype in (_IMAGE, _COMPRESSED)
                and t.topic != depth_topic
                and "depth" not in t.topic.lower()
            ]
            colour_info = _nearest_info(_colour_topic(path, colours, camera_topic), infos)
            if colour_info is None and camera is None:
                raise TruthSourceError(f"{path}: no CameraInfo topic for the camera")
            depth_info = _nearest_info(depth_topic, infos) or colour_info
            state = _DepthState(s, track, max_dt_ns, interpolation)
            if colour_info is None:
                state.colour = camera
            wanted = [t for t in dict.fromkeys([colour_info, depth_info, depth_topic]) if t]
            for raw in log.messages(wanted):
                if raw.topic == depth_topic:
                    msg = log.decode(raw)
                    stamp = adapters.stamp_ns(msg)
                    where = f"{path}: {depth_topic} at {stamp} ns"
                    state.depth_image(stamp, msg, where)
                    continue
                if raw.topic == colour_info and state.colour is None:
                    state.colour = adapters.camera_model_from_info(log.decode(raw))
                if raw.topic == depth_info and state.depth_model is None:
                    state.depth_model = adapters.camera_model_from_info(log.decode(raw))
                    state.check_registration(path, depth_topic)
    except TruthSourceError:
        raise
    except RatkfError as err:
        raise TruthSourceError(f"{path}: {err}") from err
    if state.colour is None:
        raise TruthSourceError(f"{path}: CameraInfo topic {colour_info} has no message")
    if n and not state.seen_any:
        raise TruthSourceError(
            f"{path}: no {depth_topic} image within {max_dt_ns / 1e6:g} ms of any first-sighting "
            "stamp of the run: is it the run's log?"
        )
    pts, depth, reason = state.finish()
    registered = (
        "own CameraInfo " + depth_info
        if depth_info is not None and depth_info != colour_info
        else "registered"
    )
    detail = (
        f"depth truth {depth_topic} ({state.encoding or '?'}, {registered}, {interpolation} "
        f"pixel, max dt {max_dt_ns / 1e6:g} ms), placed with the run's camera pose"
    )
    return _result("depth", path, "run", s, pts, depth, reason, detail)


class _DepthState:
    """Streaming match of depth images to first stamps (the nearest image within max dt)."""

    def __init__(self, s: Sightings, track: CameraTrack, max_dt_ns: int, interp: str) -> None:
        self.s = s
        self.track = track
        self.max_dt = max_dt_ns
        self.interp = interp
        self.colour: CameraModel | None = None
        self.depth_model: CameraModel | None = None
        self.encoding = ""
        self.stamps, self.inverse = np.unique(s.first_stamp_ns, return_inverse=True)
        self.best_dt = np.full(self.stamps.size, np.iinfo(np.int64).max, dtype=np.int64)
        self.z = np.full(s.ids.size, np.nan)
        self.rays: NDArray[np.float64] | None = None
        self.seen_any = False

    def check_registration(self, path: Path, topic: str) -> None:
        c, d = self.colour, self.depth_model
        if c is None or d is None or c is d:
            return
        if d.frame_id.lstrip("/") != c.frame_id.lstrip("/"):
            raise TruthSourceError(
                f"{path}: depth topic {topic} is in frame {d.frame_id!r}, the camera in "
                f"{c.frame_id!r}: unregistered depth is not supported (record registered "
                "depth, e.g. aligned_depth_to_color)"
            )

    def _rays(self) -> NDArray[np.float64]:
        if self.rays is None:
            assert self.colour is not None
            self.rays = self.colour.raw_to_rays(self.s.first_uv)
        return self.rays

    def depth_image(self, stamp: int, msg: Any, where: str) -> None:
        lo = np.searchsorted(self.stamps, stamp - self.max_dt, side="left")
        hi = np.searchsorted(self.stamps, stamp + self.max_dt, side="right")
        if hi <= lo:
            return
        cand = np.arange(lo, hi)
        dt = np.abs(self.stamps[cand] - stamp)
        cand = cand[dt < self.best_dt[cand]]
        if cand.size == 0:
            return
        if self.colour is None:
            return  # no camera model yet: the pixels cannot be related
        depth = _depth_metres(msg, where)
        self.encoding = str(msg.encoding)
        model = self.depth_model if self.depth_model is not None else self.colour
        if depth.shape != (model.height, model.width):
            raise TruthSourceError(
                f"{where}: depth image {depth.shape[1]}x{depth.shape[0]} but its CameraInfo "
                f"says {model.width}x{model.height}"
            )
        self.best_dt[cand] = np.abs(self.stamps[cand] - stamp)
        rows = np.flatnonzero(np.isin(self.inverse, cand))
        if model is self.colour:
            uv = self.s.first_uv[rows]
        else:
            r = self._rays()[rows]
            uv = model.normalized_to_raw(r[:, :2] / r[:, 2:3])
        self.z[rows] = _sample(depth, uv, self.interp)
        self.seen_any = True

    def finish(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int8]]:
        n = self.s.ids.size
        reason = np.full(n, _OK, dtype=np.int8)
        matched = self.best_dt[self.inverse] <= self.max_dt
        reason[~matched] = _NO_IMAGE
        reason[matched & ~np.isfinite(self.z)] = _INVALID
        rows, exact = self.track.indices(self.s.first_stamp_ns)
        reason[(reason == _OK) & ~exact] = _UNKNOWN
        pts = np.full((n, 3), np.nan)
        if n and self.colour is not None:
            rays = self._rays()
            q = rays * (self.z / rays[:, 2])[:, None]  # point in the first camera, m
            pts = self.track.poses(rows).apply(np.nan_to_num(q)).reshape(n, 3)
        return pts, self.z.copy(), reason


# ----------------------------------------------------------------------------- points truth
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
    reason = np.full(n, _OK, dtype=np.int8)
    reason[~(dist <= match_radius_m)] = _NO_MATCH
    reason[~exact] = _UNKNOWN
    detail = (
        f"points truth {path.name} ({known.shape[0]} points), nearest to the first ray within "
        f"{match_radius_m:g} m, run's camera pose"
    )
    return _result("points", path, "run", s, pts, depth, reason, detail)
