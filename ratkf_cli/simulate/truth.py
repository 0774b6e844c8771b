"""Ground truth of a simulated log: the sidecar ``<OUT>.truth.json`` and scoring helpers.

The truth holds the scene rectangles, the true camera model, and the true pose of the camera
optical frame (camera → world) at every image stamp, plus the true ``base_link`` pose at every
odometry stamp. :meth:`SceneTruth.true_points` turns a landmark's first sighting (stamp and raw
pixel) into the world point the pixel really sees, so estimates can be scored.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ratkf_cli.errors import RatkfError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.simulate.errors import TruthError
from ratkf_cli.simulate.scene import SceneGeometry

__all__ = [
    "TRUTH_SCHEMA",
    "TRUTH_SCHEMA_VERSION",
    "SceneTruth",
    "default_truth_path",
    "dumps_truth",
]

TRUTH_SCHEMA = "ratkf-simulate-truth"
TRUTH_SCHEMA_VERSION = 1


def default_truth_path(log_path: str | Path) -> Path:
    """``<log>.truth.json`` beside the log (a file, or a bag directory)."""
    p = Path(log_path)
    return p.with_name(p.name + ".truth.json")


def _poses_json(
    stamps_ns: NDArray[np.int64], positions: NDArray[np.float64], quats: NDArray[np.float64]
) -> list[dict[str, Any]]:
    return [
        {"stamp_ns": int(s), "position": p.tolist(), "quat_xyzw": q.tolist()}
        for s, p, q in zip(stamps_ns, positions, quats, strict=True)
    ]


def _poses_from_json(
    items: list[dict[str, Any]],
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    stamps = np.array([int(it["stamp_ns"]) for it in items], dtype=np.int64)
    pos = np.array([it["position"] for it in items], dtype=np.float64).reshape(-1, 3)
    quat = np.array([it["quat_xyzw"] for it in items], dtype=np.float64).reshape(-1, 4)
    return stamps, pos, quat


def _is_leaf_list(value: object) -> bool:
    return isinstance(value, list) and all(
        isinstance(v, (int, float)) or (isinstance(v, list) and _is_leaf_list(v)) for v in value
    )


def _dump(value: object, indent: int) -> str:
    """JSON with objects indented and numeric arrays kept on one line."""
    pad, inner = " " * indent, " " * (indent + 2)
    if isinstance(value, dict):
        if not value:
            return "{}"
        items = [f"{inner}{json.dumps(str(k))}: {_dump(v, indent + 2)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(value, list) and value and not _is_leaf_list(value):
        items = [f"{inner}{_dump(v, indent + 2)}" for v in value]
        return "[\n" + ",\n".join(items) + "\n" + pad + "]"
    if isinstance(value, dict | list) and not value:
        return json.dumps(value)
    if isinstance(value, list):
        return json.dumps(value, separators=(", ", ": "), allow_nan=False)
    return json.dumps(value, allow_nan=False)


def dumps_truth(doc: dict[str, Any]) -> str:
    """Serialise a truth document (deterministic: same input, same text)."""
    return _dump(doc, 0) + "\n"


@dataclass(frozen=True, slots=True, eq=False)
class SceneTruth:
    """Ground truth of one simulated log.

    Attributes:
        geometry: scene rectangles, world frame.
        camera: the true camera model (raw pixels ↔ rays).
        world_frame: name of the world frame (``odom``).
        camera_frame: name of the camera optical frame.
        image_stamps_ns: ``(M,)`` int64 image stamps, ascending, ns.
        camera_positions: ``(M, 3)`` camera centre in the world at each image, m.
        camera_quat_xyzw: ``(M, 4)`` rotation camera → world at each image.
        base_stamps_ns: ``(N,)`` int64 odometry stamps, ns (may be empty).
        base_positions: ``(N, 3)`` true base origin at each odometry stamp, m.
        base_quat_xyzw: ``(N, 4)`` true rotation base → world.
        document: the whole JSON document (scenario parameters, noise levels, topics ...).
    """

    geometry: SceneGeometry
    camera: CameraModel
    world_frame: str
    camera_frame: str
    image_stamps_ns: NDArray[np.int64]
    camera_positions: NDArray[np.float64]
    camera_quat_xyzw: NDArray[np.float64]
    base_stamps_ns: NDArray[np.int64]
    base_positions: NDArray[np.float64]
    base_quat_xyzw: NDArray[np.float64]
    document: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ I/O
    @staticmethod
    def from_document(doc: dict[str, Any], source: str = "truth") -> SceneTruth:
        """Build from a parsed truth document (raises :class:`TruthError` on a bad one)."""
        try:
            if doc.get("schema") != TRUTH_SCHEMA:
                raise TruthError(f"{source}: not a ratkf truth file (schema {doc.get('schema')!r})")
            version = doc.get("schema_version")
            if version != TRUTH_SCHEMA_VERSION:
                raise TruthError(
                    f"{source}: unsupported truth schema_version {version!r} "
                    f"(this ratkf reads {TRUTH_SCHEMA_VERSION})"
                )
            cam = doc["camera"]
            camera = CameraModel(
                int(cam["width"]),
                int(cam["height"]),
                np.asarray(cam["K"], dtype=np.float64),
                np.asarray(cam["D"], dtype=np.float64),
                str(cam["model"]),
                str(cam["frame_id"]),
            )
            geometry = SceneGeometry.from_json(doc["scene"]["rectangles"])
            stamps, pos, quat = _poses_from_json(doc["camera_poses"])
            bstamps, bpos, bquat = _poses_from_json(doc.get("base_poses", []))
        except RatkfError as err:
            if isinstance(err, TruthError):
                raise
            raise TruthError(f"{source}: {err}") from err
        except (KeyError, TypeError, ValueError) as err:
            raise TruthError(f"{source}: malformed truth document: {err!r}") from err
        if stamps.size and np.any(np.diff(stamps) <= 0):
            raise TruthError(f"{source}: camera pose stamps are not strictly increasing")
        return SceneTruth(
            geometry,
            camera,
            str(doc["world_frame"]),
            str(doc["camera_frame"]),
            stamps,
            pos,
            quat,
            bstamps,
            bpos,
            bquat,
            doc,
        )

    @staticmethod
    def load(path: str | Path) -> SceneTruth:
        """Read a ``.truth.json`` file.

        Raises:
            TruthError: missing, unreadable, not JSON, or not a ratkf truth document.
        """
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError as err:
            raise TruthError(f"{p}: truth file not found") from err
        except (OSError, UnicodeDecodeError) as err:
            raise TruthError(f"{p}: cannot read truth file: {err}") from err
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as err:
            raise TruthError(f"{p}: invalid JSON at line {err.lineno}: {err.msg}") from err
        if not isinstance(doc, dict):
            raise TruthError(f"{p}: truth file must hold a JSON object")
        return SceneTruth.from_document(doc, str(p))

    # ------------------------------------------------------------------ poses
    def _indices(self, stamps_ns: NDArray[np.int64]) -> NDArray[np.intp]:
        s = np.asarray(stamps_ns, dtype=np.int64).ravel()
        idx = np.searchsorted(self.image_stamps_ns, s)
        idx_c = np.clip(idx, 0, max(self.image_stamps_ns.size - 1, 0))
        bad = (idx >= self.image_stamps_ns.size) | (self.image_stamps_ns[idx_c] != s)
        if bad.any():
            first = int(s[np.argmax(bad)])
            raise TruthError(
                f"stamp {first!r} ns is not an image stamp of the truth "
                f"({int(bad.sum())} of {s.size} stamps unknown)"
            )
        return idx_c

    def camera_poses(self, stamps_ns: NDArray[np.int64]) -> RigidTransform:
        """True ``world ← camera optical frame`` at image stamps (vectorised transform).

        Raises:
            TruthError: a stamp that is not an image stamp.
        """
        idx = self._indices(stamps_ns)
        return RigidTransform(
            Rotation.from_quat(self.camera_quat_xyzw[idx]), self.camera_positions[idx]
        )

    def camera_pose(self, stamp_ns: int) -> RigidTransform:
        """True ``world ← camera optical frame`` at one image stamp."""
        poses = self.camera_poses(np.array([stamp_ns], dtype=np.int64))
        return RigidTransform(poses.rotation[0], poses.translation[0])

    # ------------------------------------------------------------------ scoring
    def intersect(
        self, origins: NDArray[np.float64], dirs: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """Ray cast against the scene; see :meth:`SceneGeometry.intersect`."""
        return self.geometry.intersect(origins, dirs)

    def _cast_pixels(
        self, stamps_ns: NDArray[np.int64], uv_raw: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        uv = np.asarray(uv_raw, dtype=np.float64).reshape(-1, 2)
        stamps = np.asarray(stamps_ns, dtype=np.int64).ravel()
        if stamps.size != uv.shape[0]:
            raise TruthError(f"{stamps.size} stamps for {uv.shape[0]} pixels")
        if uv.shape[0] == 0:
            return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))
        rays_c = self.camera.raw_to_rays(uv)
        poses = self.camera_poses(stamps)
        dirs = poses.rotation.apply(rays_c)
        points, depth, _ = self.intersect(poses.translation, dirs)
        return points, depth, rays_c

    def true_points(
        self, first_stamp_ns: NDArray[np.int64], first_uv_raw: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """World points seen through raw pixels at image stamps.

        Args:
            first_stamp_ns: ``(N,)`` int64 image stamps (a landmark's first sighting), ns.
            first_uv_raw: ``(N, 2)`` raw (distorted) pixels ``(u, v)`` at those stamps.

        Returns:
            ``(N, 3)`` world points, m (NaN where the ray misses the scene).

        Raises:
            TruthError: a stamp that is not an image stamp, or mismatched lengths.
        """
        return self._cast_pixels(first_stamp_ns, first_uv_raw)[0]

    def true_depths(
        self, first_stamp_ns: NDArray[np.int64], first_uv_raw: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Depth (along the optical axis, m) of the points of :meth:`true_points`.

        Returns:
            ``(N,)`` depths ``z`` in the camera optical frame at that stamp (inf on a miss).
        """
        _, depth, rays_c = self._cast_pixels(first_stamp_ns, first_uv_raw)
        return depth * rays_c[:, 2] if depth.size else depth

    def project(
        self, stamp_ns: int, points_w: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Project world points into the raw image at an image stamp (true pose and lens).

        Args:
            stamp_ns: an image stamp, ns.
            points_w: ``(N, 3)`` world points, m.

        Returns:
            ``uv_raw`` ``(N, 2)`` raw pixels and ``depth`` ``(N,)`` optical-axis depth, m.
            Points at or behind the camera get NaN pixels. Occlusion is not checked.
        """
        pose = self.camera_pose(stamp_ns)
        q = pose.inverse().apply(np.asarray(points_w, dtype=np.float64).reshape(-1, 3))
        q = q.reshape(-1, 3)
        front = q[:, 2] > 0
        uv = np.full((q.shape[0], 2), np.nan)
        if front.any():
            uv[front] = self.camera.normalized_to_raw(q[front, :2] / q[front, 2:3])
        return uv, q[:, 2]

    def visible(
        self, stamp_ns: int, points_w: NDArray[np.float64], *, tol_m: float = 1e-6
    ) -> NDArray[np.bool_]:
        """Whether each world point is the first surface hit on its ray from the camera.

        Returns:
            ``(N,)`` bool: in front of the camera and not occluded (to ``tol_m``). Whether the
            pixel lies inside the image is not checked.
        """
        pose = self.camera_pose(stamp_ns)
        p = np.asarray(points_w, dtype=np.float64).reshape(-1, 3)
        d = p - pose.translation
        dist = np.linalg.norm(d, axis=1)
        _, depth, _ = self.intersect(np.broadcast_to(pose.translation, p.shape), d)
        zc = pose.inverse().apply(p).reshape(-1, 3)[:, 2]
        seen: NDArray[np.bool_] = (zc > 0) & (depth >= dist - tol_m)
        return seen
