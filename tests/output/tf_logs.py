"""A check of an output's whole tf tree (issue 17); the logs come from ``rewritten_logs``."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

TF_TYPE = "tf2_msgs/msg/TFMessage"


def _decoded(path: Path, topics: list[str] | None = None) -> list[tuple[object, object, object]]:
    """``(schema, channel, message)`` of every message on ``topics`` (all when None)."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(s, c, m) for s, c, _, m in reader.iter_decoded_messages(topics=topics)]


def _stamp(t: object) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)  # type: ignore[attr-defined]


@dataclass
class TfTree:
    """Every link of an output's tf topics: ``parents[child]`` = every parent seen,
    ``samples[(parent, child)]`` = ``(stamp_ns, xyz, quat_xyzw)`` sorted (static: one)."""

    parents: dict[str, set[str]] = field(default_factory=lambda: defaultdict(set))
    static: set[tuple[str, str]] = field(default_factory=set)
    samples: dict[tuple[str, str], list[tuple[int, NDArray[np.float64], NDArray[np.float64]]]] = (
        field(default_factory=lambda: defaultdict(list))
    )

    def at(self, parent: str, child: str, stamp_ns: int) -> tuple[NDArray[np.float64], Rotation]:
        """``parent <- child`` at ``stamp_ns`` (dynamic: interpolated between samples
        bracketing the stamp; AssertionError when none do)."""
        rows = sorted(self.samples[(parent, child)], key=lambda r: r[0])
        if (parent, child) in self.static:
            _, xyz, q = rows[-1]
            return xyz, Rotation.from_quat(q)
        stamps = np.array([r[0] for r in rows])
        assert stamps[0] <= stamp_ns <= stamps[-1], f"{parent}->{child} not at {stamp_ns}"
        i = int(np.searchsorted(stamps, stamp_ns))
        if stamps[i] == stamp_ns:
            return rows[i][1], Rotation.from_quat(rows[i][2])
        a, b = rows[i - 1], rows[i]
        w = (stamp_ns - a[0]) / (b[0] - a[0])
        rot = Slerp([0.0, 1.0], Rotation.from_quat([a[2], b[2]]))(w)
        return (1 - w) * a[1] + w * b[1], rot


def read_tf_tree(path: Path) -> TfTree:
    """Decode every ``TFMessage`` topic of the MCAP ``path`` (``/tf``, ``/tf_static``)."""
    tree = TfTree()
    for schema, channel, msg in _decoded(path):
        if schema is None or schema.name != TF_TYPE:  # type: ignore[attr-defined]
            continue
        static = channel.topic.endswith("tf_static")  # type: ignore[attr-defined]
        for t in msg.transforms:  # type: ignore[attr-defined]
            parent, child = t.header.frame_id.lstrip("/"), t.child_frame_id.lstrip("/")
            tree.parents[child].add(parent)
            if static:
                tree.static.add((parent, child))
            tr, q = t.transform.translation, t.transform.rotation
            tree.samples[(parent, child)].append(
                (
                    _stamp(t.header.stamp),
                    np.array([tr.x, tr.y, tr.z]),
                    np.array([q.x, q.y, q.z, q.w]),
                )
            )
    return tree


def camera_poses(path: Path) -> list[tuple[int, str, NDArray[np.float64], Rotation]]:
    """``(stamp_ns, world_frame, centre, rotation)`` of every ``/ratkf/camera_pose``."""
    out = []
    for _, _, msg in _decoded(path, ["/ratkf/camera_pose"]):
        h, p = msg.header, msg.pose  # type: ignore[attr-defined]
        q = p.orientation
        out.append(
            (
                _stamp(h.stamp),
                h.frame_id,
                np.array([p.position.x, p.position.y, p.position.z]),
                Rotation.from_quat([q.x, q.y, q.z, q.w]),
            )
        )
    return out


def assert_one_tf_tree(path: Path, camera_frame: str) -> TfTree:
    """Assert one parent per frame in the output ``path``, and at every image stamp a
    path from the world frame to ``camera_frame`` placing the camera at its
    ``/ratkf/camera_pose`` (1e-6 m, 1e-6 rad)."""
    tree = read_tf_tree(path)
    doubled = {c: sorted(p) for c, p in tree.parents.items() if len(p) != 1}
    assert not doubled, f"frames with several parents: {doubled}"
    parent = {c: next(iter(p)) for c, p in tree.parents.items()}
    poses = camera_poses(path)
    assert poses
    for stamp, world, centre, rotation in poses:
        chain = [camera_frame]
        while chain[-1] != world:
            assert chain[-1] in parent, f"{chain[-1]!r} has no parent: no path from {world!r}"
            chain.append(parent[chain[-1]])
            assert len(chain) < 50, "cycle"
        xyz, rot = np.zeros(3), Rotation.identity()
        for child, par in zip(chain, chain[1:], strict=False):
            t, r = tree.at(par, child, stamp)
            xyz, rot = r.apply(xyz) + t, r * rot
        np.testing.assert_allclose(xyz, centre, atol=1e-6)
        assert (rot.inv() * rotation).magnitude() < 1e-6
    return tree
