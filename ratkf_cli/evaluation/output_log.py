"""Read what ``ratkf eval`` needs from a ``ratkf run`` output MCAP, in one streaming pass.

Topics read (``formats/README.md``): ``/ratkf/<m>/map`` (the messages of the last log time
together are the final map, a map may be split into several messages of one log time;
earlier maps, ``--map-every`` snapshots, are kept for NEES over time),
``/ratkf/<m>/diagnostics`` (every ``UpdateDiagnostics``), ``/ratkf/camera_pose`` (the run's
camera pose at every processed image)
and the first copied ``sensor_msgs/msg/CameraInfo`` if any; plus the MCAP metadata record
``"ratkf"`` (the run configuration). Messages are decoded with ``mcap_ros2``'s decoder.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import McapReader, make_reader
from mcap_ros2.decoder import DecoderFactory
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ratkf_cli.errors import RatkfError
from ratkf_cli.estimation.records import FLAG_CORRECTED, LandmarkTable
from ratkf_cli.evaluation.errors import EvalError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.topics import CAMERA_POSE_TOPIC, diagnostics_topic, map_topic, split_method_topic

__all__ = ["CameraTrack", "MethodLog", "RunOutput", "UpdateLog", "read_run_output"]

_NS = 1_000_000_000
_CAMERA_INFO = "sensor_msgs/msg/CameraInfo"


def _ns(t: Any) -> int:
    return int(t.sec) * _NS + int(t.nanosec)


@dataclass(frozen=True, slots=True, eq=False)
class CameraTrack:
    """The run's camera pose (``world ← camera optical frame``) at every processed image.

    Attributes:
        stamps_ns: ``(M,)`` int64 image stamps, ascending, ns.
        positions: ``(M, 3)`` camera centres, world frame, m.
        quat_xyzw: ``(M, 4)`` rotations camera → world.
    """

    stamps_ns: NDArray[np.int64]
    positions: NDArray[np.float64]
    quat_xyzw: NDArray[np.float64]

    def indices(self, stamps_ns: NDArray[np.int64]) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        """Row of each stamp and whether the stamp is one of :attr:`stamps_ns` exactly."""
        s = np.asarray(stamps_ns, dtype=np.int64).ravel()
        if self.stamps_ns.size == 0:
            return np.zeros(s.size, dtype=np.intp), np.zeros(s.size, dtype=bool)
        idx = np.clip(np.searchsorted(self.stamps_ns, s), 0, self.stamps_ns.size - 1)
        return idx, self.stamps_ns[idx] == s

    def poses(self, rows: NDArray[np.intp]) -> RigidTransform:
        """Vectorised ``world ← camera`` transforms at rows of the track."""
        return RigidTransform(Rotation.from_quat(self.quat_xyzw[rows]), self.positions[rows])


@dataclass(frozen=True, slots=True, eq=False)
class UpdateLog:
    """Every filter update of one method (rejected ones included), in log order.

    Attributes:
        landmark_ids: ``(U,)`` uint64.
        stamps_ns: ``(U,)`` int64 image stamp of the update, ns.
        r: ``(U,)`` applied correction coefficient (0 = not applied, 1 = no correction).
        flags: ``(U,)`` uint8 ``FLAG_*`` bits.
        depth_before: ``(U,)`` depth along the current optical axis before the update, m.
        depth_after: ``(U,)`` the same after the update, m.
    """

    landmark_ids: NDArray[np.uint64]
    stamps_ns: NDArray[np.int64]
    r: NDArray[np.float64]
    flags: NDArray[np.uint8]
    depth_before: NDArray[np.float64]
    depth_after: NDArray[np.float64]

    @property
    def applied(self) -> NDArray[np.bool_]:
        """Updates that changed the state (``r > 0``, as ``ratkf run`` counts them)."""
        out: NDArray[np.bool_] = self.r > 0.0
        return out

    @property
    def corrected(self) -> NDArray[np.bool_]:
        """Applied updates with ``r < 1`` (``FLAG_CORRECTED``)."""
        out: NDArray[np.bool_] = self.applied & ((self.flags & FLAG_CORRECTED) != 0)
        return out


@dataclass(frozen=True, slots=True, eq=False)
class MethodLog:
    """One method's results in the output.

    Attributes:
        method: method name.
        final_map: the final map: the ``/ratkf/<m>/map`` messages of the last stamp
            together, rows ordered by landmark id.
        final_stamp_ns: its stamp, ns.
        snapshots: every map ``(stamp_ns, table)`` in log-time order (the final included),
            each the union of the map messages of its stamp, rows ordered by id.
        updates: every ``UpdateDiagnostics``.
    """

    method: str
    final_map: LandmarkTable
    final_stamp_ns: int
    snapshots: tuple[tuple[int, LandmarkTable], ...]
    updates: UpdateLog


@dataclass(frozen=True, slots=True, eq=False)
class RunOutput:
    """What ``ratkf eval`` reads from one output MCAP.

    Attributes:
        path: the output file.
        config: the run configuration (metadata record ``"ratkf"``, key ``"config"``), or ``{}``.
        input_path: the run's input log as recorded in the metadata, or ``None``.
        camera_track: the run's camera poses.
        methods: per method, in topic order.
        camera_model: the first copied CameraInfo of the output, or ``None`` (``--no-copy-input``).
        world_frame: frame of the maps.
    """

    path: Path
    config: dict[str, Any]
    input_path: Path | None
    camera_track: CameraTrack
    methods: dict[str, MethodLog] = field(default_factory=dict)
    camera_model: CameraModel | None = None
    world_frame: str = ""


def _table(msg: Any) -> LandmarkTable:
    lms = msg.landmarks
    n = len(lms)
    num = np.array(
        [
            (
                lm.position.x,
                lm.position.y,
                lm.position.z,
                lm.status,
                lm.sightings,
                lm.updates,
                lm.first_u,
                lm.first_v,
                lm.last_r,
                lm.nis,
            )
            for lm in lms
        ],
        dtype=np.float64,
    ).reshape(n, 10)
    return LandmarkTable(
        ids=np.array([lm.id for lm in lms], dtype=np.uint64),
        positions_xyz=num[:, 0:3].copy(),
        covariances=np.array([lm.covariance for lm in lms], dtype=np.float64).reshape(n, 3, 3),
        status=num[:, 3].astype(np.uint8),
        sightings=num[:, 4].astype(np.uint32),
        updates=num[:, 5].astype(np.uint32),
        first_stamp_ns=np.array([_ns(lm.first_stamp) for lm in lms], dtype=np.int64),
        first_uv=num[:, 6:8].astype(np.float32),
        last_r=num[:, 8].copy(),
        nis=num[:, 9].copy(),
    )


def _add_map_part(
    maps: list[tuple[int, list[LandmarkTable]]], stamp: int, part: LandmarkTable
) -> None:
    """Add one map message: a part of the map of its stamp (parts of a map share it)."""
    if maps and maps[-1][0] == stamp:
        maps[-1][1].append(part)
    else:
        maps.append((stamp, [part]))


def _by_id(parts: list[LandmarkTable]) -> LandmarkTable:
    """The union of a map's parts, rows ordered by landmark id."""
    fields = LandmarkTable.__slots__
    joined = [np.concatenate([getattr(p, f) for p in parts]) for f in fields]
    order = np.argsort(joined[0], kind="stable")
    return LandmarkTable(*(a.take(order, axis=0) for a in joined))


def _updates(
    chunks: list[NDArray[np.float64]], ids: list[NDArray[np.uint64]], stamps: list[int]
) -> UpdateLog:
    data = np.concatenate(chunks) if chunks else np.zeros((0, 5))
    sizes = [c.shape[0] for c in chunks]
    return UpdateLog(
        landmark_ids=np.concatenate(ids) if ids else np.zeros(0, dtype=np.uint64),
        stamps_ns=np.repeat(np.array(stamps, dtype=np.int64), sizes),
        r=data[:, 1].copy(),
        flags=data[:, 2].astype(np.uint8),
        depth_before=data[:, 3].copy(),
        depth_after=data[:, 4].copy(),
    )


#: the metadata record every ``ratkf run`` output holds (``output.writer.METADATA_NAME``)
_RATKF_METADATA = "ratkf"

_INPUT_MAGIC = {
    b"#ROSBAG V2.0\n": "a ROS 1 bag",
    b"SQLite format 3\x00": "a rosbag2 sqlite3 storage file",
}


def input_log_kind(path: Path) -> str | None:
    """What input log ``path`` is (``"a ROS 1 bag"``, ``"a rosbag2 bag"``, ...), or
    ``None`` when it may be an output: a ratkf output is always a bare MCAP."""
    if path.is_dir():
        return "a rosbag2 bag" if (path / "metadata.yaml").is_file() else "a directory"
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError:
        return None
    for magic, kind in _INPUT_MAGIC.items():
        if head.startswith(magic):
            return kind
    return None


def read_run_output(path: str | Path, methods: Sequence[str] = ()) -> RunOutput:
    """Stream a ``ratkf run`` output MCAP once and collect maps, updates and camera poses.

    Args:
        path: the output MCAP.
        methods: methods to read (all methods of the output when empty).

    Returns:
        The run output; memory grows with the number of map messages and updates, not images.

    Raises:
        EvalError: missing or unreadable file, not a ratkf output, no map, an unknown method.
    """
    # Long: one streaming pass over the output, collecting every topic it scores
    p = Path(path)
    _check_output_path(p)
    try:
        with p.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            if summary is None:
                raise EvalError(f"{p}: MCAP has no summary section (truncated?)")
            if not any(m.name == _RATKF_METADATA for m in summary.metadata_indexes):
                raise EvalError(
                    f"{p}: this is an MCAP log without the {_RATKF_METADATA!r} metadata "
                    f"record, not a ratkf output (run `ratkf run {p} -o OUT.mcap` first, "
                    "then give it OUT.mcap)"
                )
            channels = {
                ch.topic: summary.schemas.get(ch.schema_id) for ch in summary.channels.values()
            }
            wanted = _wanted_methods(p, list(channels), methods)
            info_topics = [
                t for t, s in channels.items() if s is not None and s.name == _CAMERA_INFO
            ]
            topics = [CAMERA_POSE_TOPIC, *info_topics]
            for m in wanted:
                topics += [map_topic(m), diagnostics_topic(m)]
            config, input_path = _run_metadata(reader)
            pose_rows: list[tuple[float, ...]] = []
            pose_ns: list[int] = []
            snaps: dict[str, list[tuple[int, list[LandmarkTable]]]] = {m: [] for m in wanted}
            upd: dict[str, list[NDArray[np.float64]]] = {m: [] for m in wanted}
            upd_ids: dict[str, list[NDArray[np.uint64]]] = {m: [] for m in wanted}
            upd_ns: dict[str, list[int]] = {m: [] for m in wanted}
            camera: CameraModel | None = None
            world = ""
            for _s, channel, _message, msg in reader.iter_decoded_messages(
                topics=topics, log_time_order=True
            ):
                topic = channel.topic
                if topic == CAMERA_POSE_TOPIC:
                    q, o = msg.pose.position, msg.pose.orientation
                    pose_ns.append(_ns(msg.header.stamp))
                    pose_rows.append((q.x, q.y, q.z, o.x, o.y, o.z, o.w))
                    world = world or str(msg.header.frame_id)
                elif topic in info_topics:
                    if camera is None:
                        camera = _camera(msg, p, topic)
                elif topic.endswith("/map"):
                    _add_map_part(snaps[topic.split("/")[2]], _ns(msg.header.stamp), _table(msg))
                else:
                    m = topic.split("/")[2]
                    upd_ns[m].append(_ns(msg.header.stamp))
                    u = msg.updates
                    upd_ids[m].append(np.array([x.landmark_id for x in u], dtype=np.uint64))
                    upd[m].append(
                        np.array(
                            [(0.0, x.r, x.flags, x.depth_before, x.depth_after) for x in u],
                            dtype=np.float64,
                        ).reshape(len(u), 5)
                    )
    except (McapError, OSError, ValueError, KeyError, EOFError) as err:
        raise EvalError(f"{p}: cannot read the output MCAP: {err}") from err
    arr = np.array(pose_rows, dtype=np.float64).reshape(-1, 7)
    stamps = np.array(pose_ns, dtype=np.int64)
    order = np.argsort(stamps, kind="stable")
    track = CameraTrack(stamps[order], arr[order, :3], arr[order, 3:])
    out: dict[str, MethodLog] = {}
    for m in wanted:
        if not snaps[m]:
            raise EvalError(f"{p}: topic {map_topic(m)} has no message")
        maps = tuple((stamp, _by_id(parts)) for stamp, parts in snaps[m])
        last_ns, last = maps[-1]
        out[m] = MethodLog(m, last, last_ns, maps, _updates(upd[m], upd_ids[m], upd_ns[m]))
    return RunOutput(p, config, input_path, track, out, camera, world)


def _wanted_methods(p: Path, topics: list[str], methods: Sequence[str]) -> list[str]:
    """The methods to read: ``methods``, or every method with a map topic when empty.

    Raises:
        EvalError: no map topic, or a method of ``methods`` without one.
    """
    found = [mt[0] for t in topics if (mt := split_method_topic(t)) and mt[1] == "map"]
    if not found:
        raise EvalError(f"{p}: no /ratkf/<method>/map topic: not a ratkf run output")
    for m in methods:
        if m not in found:
            raise EvalError(f"{p}: method {m!r} is not in the output (methods: {', '.join(found)})")
    return list(methods) or found


def _check_output_path(p: Path) -> None:
    """Raise :class:`EvalError` unless ``p`` is a file and not an input log."""
    if not p.exists():
        raise EvalError(f"{p}: output log not found")
    kind = input_log_kind(p)
    if kind is not None:
        raise EvalError(
            f"{p}: this is {kind}, not a ratkf output (run `ratkf run {p} -o OUT.mcap` "
            "first, then give it OUT.mcap)"
        )
    if not p.is_file():
        raise EvalError(f"{p}: not a file")


def _run_metadata(reader: McapReader) -> tuple[dict[str, Any], Path | None]:
    """The run configuration and the input path of the output's ``"ratkf"`` record."""
    config: dict[str, Any] = {}
    input_path: Path | None = None
    for rec in reader.iter_metadata():
        if rec.name == "ratkf":
            if "config" in rec.metadata:
                config = json.loads(rec.metadata["config"])
            if rec.metadata.get("input"):
                input_path = Path(rec.metadata["input"])
    return config, input_path


def _camera(msg: Any, path: Path, topic: str) -> CameraModel | None:
    from ratkf_cli.logio.adapters import camera_model_from_info

    try:
        return camera_model_from_info(msg)
    except RatkfError as err:
        raise EvalError(f"{path}: {topic}: bad CameraInfo: {err}") from err
