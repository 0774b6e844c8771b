"""Depth truth: a depth image topic of a log, at the first raw pixel of each landmark."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import RatkfError
from ratkf_cli.evaluation.errors import TruthSourceError
from ratkf_cli.evaluation.output_log import CameraTrack
from ratkf_cli.evaluation.truth.camera import (
    CAMERA_INFO_TYPE,
    COMPRESSED_TYPE,
    IMAGE_TYPE,
    colour_topic,
    nearest_info,
)
from ratkf_cli.evaluation.truth.common import (
    DEPTH_EDGE,
    EDGE_JUMP,
    EDGE_RADIUS_PX,
    INVALID_DEPTH,
    NO_DEPTH_IMAGE,
    OK,
    UNKNOWN_STAMP,
    Sightings,
    TruthPoints,
    depth_edges,
    edge_detail,
    truth_points,
)
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.topics import is_output_topic

__all__ = ["DEPTH_ENCODINGS", "depth_truth"]

#: Depth encodings understood and their scale to metres.
DEPTH_ENCODINGS = {"16UC1": 1e-3, "mono16": 1e-3, "32FC1": 1.0}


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


def _support(
    depth: NDArray[np.float64], uv: NDArray[np.float64], radius: int
) -> NDArray[np.float64]:
    """``(K, S, S)`` depths of the ``S × S`` pixels (``S = 2 radius + 1``) around the nearest
    pixel of each ``uv`` ``(K, 2)`` of an ``(H, W)`` metre image, m; NaN where invalid or
    off the image."""
    h, w = depth.shape
    d = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
    r = np.arange(-radius, radius + 1)
    cols = np.rint(uv[:, 0]).astype(np.int64)[:, None, None] + r[None, None, :]
    rows = np.rint(uv[:, 1]).astype(np.int64)[:, None, None] + r[None, :, None]
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    out: NDArray[np.float64] = np.where(
        inside, d[np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)], np.nan
    )
    return out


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
    edge_radius_px: int = EDGE_RADIUS_PX,
    edge_jump: float = EDGE_JUMP,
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
        edge_radius_px: half side of the depth-image support read around each first
            pixel, px (0: no depth-edge test); a landmark whose support straddles a depth
            discontinuity (:func:`~ratkf_cli.evaluation.truth.common.depth_edges`, invalid
            pixels ignored) gets ``depth_edge``.
        edge_jump: relative depth jump between adjacent support pixels of an edge.

    Raises:
        TruthSourceError: no or several depth topics, no CameraInfo, unsupported encoding,
            an unregistered depth camera, or no depth image near any first stamp.
    """
    # Long (a third is docstring): topic and CameraInfo choice, then one pass over the log
    from ratkf_cli.logio import adapters
    from ratkf_cli.logio.reader import open_log

    if interpolation not in ("nearest", "bilinear"):
        raise TruthSourceError(f"unknown depth interpolation {interpolation!r}")
    n = s.ids.size
    try:
        with open_log(path) as log:
            topics = [t for t in log.topics() if t.count > 0 and not is_output_topic(t.topic)]
            raw_images = [t.topic for t in topics if t.msgtype == IMAGE_TYPE]
            infos = [t.topic for t in topics if t.msgtype == CAMERA_INFO_TYPE]
            depth_topic = _choose_depth_topic(path, raw_images, depth_topic)
            colours = [
                t.topic
                for t in topics
                if t.msgtype in (IMAGE_TYPE, COMPRESSED_TYPE)
                and t.topic != depth_topic
                and "depth" not in t.topic.lower()
            ]
            colour_info = nearest_info(colour_topic(path, colours, camera_topic), infos)
            if colour_info is None and camera is None:
                raise TruthSourceError(f"{path}: no CameraInfo topic for the camera")
            depth_info = nearest_info(depth_topic, infos) or colour_info
            state = _DepthState(s, track, max_dt_ns, interpolation, (edge_radius_px, edge_jump))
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
    detail += edge_detail(edge_radius_px, edge_jump)
    return truth_points("depth", path, "run", s, pts, depth, reason, detail)


def _choose_depth_topic(path: Path, raw_images: list[str], depth_topic: str | None) -> str:
    """The depth topic: ``depth_topic`` if it is one of the log's ``raw_images``
    (``sensor_msgs/msg/Image`` topics), else the only one with ``depth`` in its name.

    Raises:
        TruthSourceError: not an Image topic, or no or several depth topics.
    """
    if depth_topic is not None:
        if depth_topic not in raw_images:
            raise TruthSourceError(
                f"{path}: --truth-depth-topic {depth_topic!r} is not a sensor_msgs/msg/Image "
                f"topic of the log (Image topics: {', '.join(raw_images) or 'none'})"
            )
        return depth_topic
    cands = [t for t in raw_images if "depth" in t.lower()]
    if not cands:
        sidecar = path.with_name(path.name + ".truth.json")
        hint = (
            f"; use --truth {sidecar} for the simulator's scene truth" if sidecar.exists() else ""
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
    return cands[0]


class _DepthState:
    """Streaming match of depth images to first stamps (the nearest image within max dt)."""

    def __init__(
        self,
        s: Sightings,
        track: CameraTrack,
        max_dt_ns: int,
        interp: str,
        edge: tuple[int, float] = (EDGE_RADIUS_PX, EDGE_JUMP),
    ) -> None:
        self.s = s
        self.edge_radius, self.edge_jump = edge
        self.edge = np.zeros(s.ids.size, dtype=bool)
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
        if self.edge_radius > 0:
            support = _support(depth, uv, self.edge_radius)
            self.edge[rows] = depth_edges(support, self.edge_jump)
        self.seen_any = True

    def finish(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int8]]:
        n = self.s.ids.size
        reason = np.full(n, OK, dtype=np.int8)
        matched = self.best_dt[self.inverse] <= self.max_dt
        reason[~matched] = NO_DEPTH_IMAGE
        reason[matched & ~np.isfinite(self.z)] = INVALID_DEPTH
        reason[(reason == OK) & self.edge] = DEPTH_EDGE
        rows, exact = self.track.indices(self.s.first_stamp_ns)
        reason[(reason == OK) & ~exact] = UNKNOWN_STAMP
        pts = np.full((n, 3), np.nan)
        if n and self.colour is not None:
            rays = self._rays()
            q = rays * (self.z / rays[:, 2])[:, None]  # point in the first camera, m
            pts = self.track.poses(rows).apply(np.nan_to_num(q)).reshape(n, 3)
        return pts, self.z.copy(), reason
