"""CDR encoders of the per-image output messages (a measured hot path).

The output writer serialises every message it writes at each image here, except the
``PointCloud2`` (:mod:`.cloud`): ``LandmarkArray``
(``/landmarks``, ``/map``), ``FrameDiagnostics`` (one ``UpdateDiagnostics`` per update),
``MarkerArray`` (``/ellipsoids``), ``ImageAnnotations`` (``/ratkf/tracks``), and the small
fixed ones ``PoseStamped`` (``/ratkf/camera_pose``), ``TFMessage`` (``/tf``) and
``DiagnosticArray`` (``/diagnostics``). Built as rosbags message objects, one Python
object per row, a 10,000-landmark map costs about 0.5 s per write (``benchmarks/``) and
even the fixed messages cost tens of microseconds each; the encoders here write the same
bytes with numpy structured arrays and ``struct`` in a fraction of that.

They are the narrow fast path of ``STYLE.md``: rosbags stays the reference. The builders
of ``tests/output/reference_messages.py`` build the message objects, and
``tests/output/test_cdr.py`` checks, on random inputs (empty arrays, odd and UTF-8 string
lengths, non-finite rows and poses, every alignment phase), that each encoder's bytes
equal ``serialize_cdr`` of the builder's message byte for byte;
``tests/output/test_write_frame_bytes.py`` checks whole frames written by the writer.

How: the sequences of fixed-size elements are laid out as numpy structured arrays and
the parts before a sequence (header, method, counts) and the fixed messages are written
piece by piece, both with the CDR rules of :mod:`ratkf_cli.output.cdr_layout`.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.records import FrameCounts, LandmarkTable, UpdateBatch
from ratkf_cli.output.cdr_layout import POSE_F64, TIME, U32, CdrStream, put_sequence
from ratkf_cli.output.conventions import PIXEL_CORNER_OFFSET, pose_parts, split_stamp_ns
from ratkf_cli.output.diagnostics import diagnostic_statuses, frame_means
from ratkf_cli.output.ellipsoids import ELLIPSOID_SIGMAS, marker_ids
from ratkf_cli.output.finite_rows import finite_landmark_mask, finite_update_mask
from ratkf_cli.output.style import (
    STATUS_RGBA,
    TAIL_RGBA,
    TAIL_THICKNESS_PX,
    TRACK_NEW_RGBA,
    TRACK_OLD_RGBA,
    TRACK_POINT_PX,
    UNKNOWN_STATUS_RGBA,
)

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

    from ratkf_cli.geometry.pose import CameraPose
    from ratkf_cli.health.verdict import Health

__all__ = [
    "diagnostics_array_cdr",
    "ellipsoid_markers_cdr",
    "frame_diagnostics_cdr",
    "landmark_array_cdr",
    "pose_messages_cdr",
    "track_annotations_cdr",
]

_COUNTS = struct.Struct("<6I")  # FrameDiagnostics tracked … diverged_total
_MEANS = struct.Struct("<2d")  # FrameDiagnostics mean_nis, mean_r
_COLOUR = struct.Struct("<4d")  # foxglove_msgs/Color r g b a
_COLOUR_AND_F64 = struct.Struct("<5d")  # fill_color, then thickness


def pose_messages_cdr(
    stamp_ns: int, world_frame: str, camera_frame: str, pose: CameraPose
) -> tuple[bytes, bytes] | None:
    """CDR bytes of :func:`reference_messages.camera_pose_stamped` and
    :func:`reference_messages.tf_message` (same values, one quaternion for both).

    Args:
        stamp_ns: image stamp, ns (header stamps).
        world_frame: header frame_id (parent frame of the transform).
        camera_frame: ``child_frame_id`` of the transform (camera optical frame).
        pose: camera pose (``rotation_wc`` ``(3, 3)`` camera → world, ``center_w``
            ``(3,)`` m).

    Returns:
        ``(pose_stamped_cdr, tf_message_cdr)``, each equal to ``serialize_cdr`` of the
        builder's message, or ``None`` when the pose holds a non-finite value (both
        builders then return ``None``).

    Raises:
        StampRangeError: the stamp does not fit ``builtin_interfaces/Time``.
    """
    parts = pose_parts(pose)
    if parts is None:
        return None
    sec, nanosec = split_stamp_ns(stamp_ns)
    values = POSE_F64.pack(*parts[0], *parts[1])  # x y z, qx qy qz qw
    stamped = CdrStream()
    stamped.header(sec, nanosec, world_frame)
    stamped.put(values, 8)
    tf = CdrStream()
    tf.put(U32.pack(1), 4)  # one TransformStamped
    tf.header(sec, nanosec, world_frame)
    tf.string(camera_frame)
    tf.put(values, 8)
    return stamped.getvalue(), tf.getvalue()


def diagnostics_array_cdr(
    stamp_ns: int,
    image_topic: str,
    entries: Sequence[tuple[str, FrameCounts, int, int]],
    skipped: Mapping[str, int] | None = None,
    health: Mapping[str, Health] | None = None,
) -> bytes:
    """CDR bytes of :func:`reference_messages.diagnostics_array` (same arguments
    but the type store).

    Returns:
        The bytes, equal to ``serialize_cdr`` of the builder's message.

    Raises:
        StampRangeError: the stamp does not fit ``builtin_interfaces/Time``.
    """
    sec, nanosec = split_stamp_ns(stamp_ns)
    statuses = diagnostic_statuses(image_topic, entries, skipped, health)
    out = CdrStream()
    out.header(sec, nanosec, "")
    out.put(U32.pack(len(statuses)), 4)
    for level, name, message, hardware_id, values in statuses:
        out.put(bytes((level,)), 1)
        out.strings((name, message, hardware_id))
        out.put(U32.pack(len(values)), 4)
        out.strings([text for key_value in values for text in key_value])
    return out.getvalue()


def _kept_rows(columns: list[NDArray[Any]], keep: NDArray[np.bool_], n: int) -> list[NDArray[Any]]:
    """The rows of ``columns`` where ``keep`` is true (``n`` of them); all kept: as given."""
    if n == len(keep):
        return columns
    idx = np.flatnonzero(keep)
    return [np.take(column, idx, axis=0) for column in columns]  # faster than column[idx]


def landmark_array_cdr(
    typestore: Typestore,
    stamp_ns: int,
    world_frame: str,
    method: str,
    table: LandmarkTable,
    keep: NDArray[np.bool_] | None = None,
) -> tuple[bytes, int]:
    """CDR bytes of :func:`reference_messages.landmark_array` (same arguments).

    Returns:
        ``(cdr, dropped)``, equal to ``serialize_cdr`` of the builder's message.

    Raises:
        StampRangeError: a stamp does not fit ``builtin_interfaces/Time``.
        ValueError: the table's arrays disagree in length (a programming error).
    """
    if keep is None:
        keep = finite_landmark_mask(table)
    sec, nanosec = split_stamp_ns(stamp_ns)
    total = len(table)
    n = int(np.count_nonzero(keep))
    columns: list[NDArray[Any]] = [
        table.ids,
        table.positions_xyz,
        table.covariances,
        table.status,
        table.sightings,
        table.updates,
        table.first_stamp_ns,
        table.first_uv,
        table.last_r,
        table.nis,
    ]
    columns = _kept_rows(columns, keep, n)
    ids, positions, covariances, status, sightings, updates, stamps, uv, last_r, nis = columns
    first_sec, first_nsec = np.divmod(np.asarray(stamps, dtype=np.int64), 10**9)
    values = {
        "id": ids,
        "position.x": positions[:, 0],
        "position.y": positions[:, 1],
        "position.z": positions[:, 2],
        "covariance": covariances.reshape(n, 9),
        "status": status,
        "sightings": sightings,
        "updates": updates,
        "first_stamp.sec": first_sec,
        "first_stamp.nanosec": first_nsec,
        "first_u": uv[:, 0],
        "first_v": uv[:, 1],
        "last_r": last_r,
        "nis": nis,
    }
    out = CdrStream()
    out.header(sec, nanosec, world_frame)
    out.string(method)
    put_sequence(out, typestore, "ratkf_msgs/msg/Landmark", n, values)
    return out.getvalue(), total - n


def frame_diagnostics_cdr(
    typestore: Typestore,
    stamp_ns: int,
    camera_frame: str,
    method: str,
    counts: FrameCounts,
    batch: UpdateBatch,
) -> tuple[bytes, int]:
    """CDR bytes of :func:`reference_messages.frame_diagnostics` (same arguments).

    Returns:
        ``(cdr, dropped)``, equal to ``serialize_cdr`` of the builder's message.

    Raises:
        StampRangeError: the stamp does not fit ``builtin_interfaces/Time``.
        ValueError: the batch's arrays disagree in length (a programming error).
    """
    keep = finite_update_mask(batch)
    sec, nanosec = split_stamp_ns(stamp_ns)
    mean_nis, mean_r, replaced = frame_means(counts)
    total = len(batch)
    n = int(np.count_nonzero(keep))
    columns: list[NDArray[Any]] = [
        batch.landmark_ids,
        batch.innovation,
        batch.nis,
        batch.r_dims,
        batch.r,
        batch.depth_before,
        batch.depth_after,
        batch.sigma_depth,
        batch.flags,
    ]
    columns = _kept_rows(columns, keep, n)
    values = dict(
        zip(
            (
                "landmark_id",
                "innovation",
                "nis",
                "r_dims",
                "r",
                "depth_before",
                "depth_after",
                "sigma_depth",
                "flags",
            ),
            columns,
            strict=True,
        )
    )
    out = CdrStream()
    out.header(sec, nanosec, camera_frame)
    out.string(method)
    out.put(
        _COUNTS.pack(
            int(counts.tracked),
            int(counts.initialized),
            int(counts.updated),
            int(counts.corrected),
            int(counts.rejected),
            int(counts.diverged_total),
        ),
        4,
    )
    out.put(_MEANS.pack(mean_nis, mean_r), 8)
    put_sequence(out, typestore, "ratkf_msgs/msg/UpdateDiagnostics", n, values)
    return out.getvalue(), total - n + replaced


def ellipsoid_markers_cdr(
    typestore: Typestore,
    stamp_ns: int,
    world_frame: str,
    method: str,
    table: LandmarkTable,
    keep: NDArray[np.bool_],
    eigenvalues: NDArray[np.float64],
    quat_xyzw: NDArray[np.float64],
) -> bytes:
    """CDR bytes of :func:`reference_messages.ellipsoid_markers` (same arguments).

    Returns:
        The bytes, equal to ``serialize_cdr`` of the builder's message.
    """
    marker_cls: Any = typestore.types["visualization_msgs/msg/Marker"]
    sec, nanosec = split_stamp_ns(stamp_ns)
    idx = np.flatnonzero(keep)
    n = int(idx.size) + 1  # the DELETEALL marker first
    scale = np.zeros((n, 3))
    scale[1:] = (2.0 * ELLIPSOID_SIGMAS) * np.sqrt(eigenvalues.take(idx, axis=0))
    positions = np.zeros((n, 3))
    positions[1:] = table.positions_xyz.take(idx, axis=0)
    quat = np.zeros((n, 4))
    quat[0, 3] = 1.0
    quat[1:] = quat_xyzw.take(idx, axis=0)
    ids = np.zeros(n, dtype=np.int32)
    ids[1:] = marker_ids(table.ids.take(idx))
    action = np.full(n, marker_cls.ADD, dtype=np.int32)
    action[0] = marker_cls.DELETEALL
    rgba = _status_rgba(table.status.take(idx))
    colours = np.empty((n, 4))
    colours[0] = UNKNOWN_STATUS_RGBA
    colours[1:] = rgba
    values: dict[str, Any] = {
        "header.stamp.sec": sec,
        "header.stamp.nanosec": nanosec,
        "id": ids,
        "type": marker_cls.SPHERE,
        "action": action,
        "lifetime.sec": 0,
        "lifetime.nanosec": 0,
        "frame_locked": 0,
        "texture.header.stamp.sec": sec,
        "texture.header.stamp.nanosec": nanosec,
        "mesh_use_embedded_materials": 0,
    }
    for i, axis in enumerate("xyz"):
        values[f"pose.position.{axis}"] = positions[:, i]
        values[f"scale.{axis}"] = scale[:, i]
    for i, axis in enumerate("xyzw"):
        values[f"pose.orientation.{axis}"] = quat[:, i]
    for i, channel in enumerate("rgba"):
        values[f"color.{channel}"] = colours[:, i]
    strings = {"header.frame_id": world_frame, "ns": method, "texture.header.frame_id": world_frame}
    out = CdrStream()
    put_sequence(out, typestore, "visualization_msgs/msg/Marker", n, values, strings)
    return out.getvalue()


def track_annotations_cdr(
    typestore: Typestore,
    stamp_ns: int,
    ids: NDArray[np.uint64],
    raw_px: NDArray[np.float32],
    tails_px: NDArray[np.float32],
    is_new: NDArray[np.bool_],
) -> tuple[bytes, int]:
    """CDR bytes of :func:`reference_messages.track_annotations` (same arguments).

    Three ``PointsAnnotation`` elements (old tracks, new tracks, one ``LINE_LIST`` of the
    thinned tails), each written piece by piece; the tails are thinned for all tracks at
    once by :func:`_tail_segments`.

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        ids: ``(M,)`` track ids (only their count is used).
        raw_px: ``(M, 2)`` current raw pixels ``u, v`` (OpenCV centre convention).
        tails_px: ``(M, K, 2)`` recent raw pixels, oldest → newest, NaN-padded.
        is_new: ``(M,)`` tracks born at this image.

    Returns:
        ``(cdr, dropped)``, equal to ``serialize_cdr`` of the builder's message.

    Raises:
        StampRangeError: the stamp does not fit ``builtin_interfaces/Time``.
    """
    sec, nanosec = split_stamp_ns(stamp_ns)
    cls: Any = typestore.types["foxglove_msgs/msg/PointsAnnotation"]
    m = int(np.asarray(ids).shape[0])
    raw = np.asarray(raw_px, dtype=np.float64).reshape(m, 2)
    tails = np.asarray(tails_px, dtype=np.float64).reshape(m, -1, 2) if m else np.zeros((0, 0, 2))
    new = np.asarray(is_new, dtype=bool).reshape(m)
    keep = np.isfinite(raw[:, 0]) & np.isfinite(raw[:, 1])
    offset = PIXEL_CORNER_OFFSET
    current = raw[keep] + offset
    segments = _tail_segments(current, tails[keep] + offset)
    new = new[keep]
    out = CdrStream()
    out.put(U32.pack(0), 4)  # circles
    out.put(U32.pack(3), 4)  # points: three annotations
    clear = (0.0, 0.0, 0.0, 0.0)
    for type_, xy, rgba, fill, px in (
        (cls.POINTS, current[~new], TRACK_OLD_RGBA, None, TRACK_POINT_PX),
        (cls.POINTS, current[new], TRACK_NEW_RGBA, None, TRACK_POINT_PX),
        (cls.LINE_LIST, segments, TAIL_RGBA, clear, TAIL_THICKNESS_PX),
    ):
        flat = np.ascontiguousarray(xy, dtype="<f8").reshape(-1)
        out.put(TIME.pack(sec, nanosec), 4)
        out.put(bytes((type_,)), 1)
        out.put(U32.pack(flat.size // 2), 4)
        out.put(flat.tobytes(), 8)
        out.put(_COLOUR.pack(*rgba), 8)
        out.put(U32.pack(0), 4)  # outline_colors: none
        out.put(_COLOUR_AND_F64.pack(*(rgba if fill is None else fill), px), 8)
    out.put(U32.pack(0), 4)  # texts
    return out.getvalue(), m - int(keep.sum())


def _tail_segments(current: NDArray[np.float64], tails: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(S, 2, 2)`` segments of :func:`reference_messages.tail_polylines`, for
    every track at once (``current`` ``(C, 2)``, ``tails`` ``(C, K, 2)``, both as drawn).

    The ``j``-th finite tail entry of a track is found without sorting its row: at
    ``K − n + j`` when its ``n`` finite entries are the row's last ones (the trackers
    roll new pixels in at the end), else where the running count of finite entries
    first exceeds ``j``. Only points are picked (flat ``take``: a fraction of the cost
    of fancy indexing on a few hundred rows), so the segments have the input's bits.
    """
    c, k = tails.shape[0], tails.shape[1]
    finite = np.isfinite(tails[:, :, 0])
    finite &= np.isfinite(tails[:, :, 1])
    n = np.add.reduce(finite, axis=1, dtype=np.int64)
    suffix = k < 2 or not (finite[:, :-1] > finite[:, 1:]).any()  # no finite before a gap
    ranks = None if suffix else np.cumsum(finite, axis=1)

    def position(j: NDArray[np.int64]) -> NDArray[np.int64]:
        """Column of each row's ``j``-th finite entry (meaningless where there is none)."""
        found: NDArray[np.int64] = (
            (k - n) + j if ranks is None else np.argmax(ranks > j[:, None], axis=1)
        )
        return found

    # each track's finite tail entries, then its current pixel (column k)
    ext = np.concatenate([tails, current[:, None]], axis=1).reshape(-1, 2)
    base = np.arange(0, c * (k + 1), k + 1)
    if k:
        last = ext.take(base + np.minimum(position(np.maximum(n - 1, 0)), k - 1), axis=0)
        same = (last[:, 0] == current[:, 0]) & (last[:, 1] == current[:, 1])
        same &= n > 0
    else:
        same = np.zeros(c, dtype=bool)
    length = n + ~same  # points of the full tail, the current pixel last

    def point(j: NDArray[np.int64]) -> NDArray[np.float64]:
        """The ``j``-th point of each full tail (``j ≥ length − 1``: the current pixel)."""
        picked: NDArray[np.float64] = ext.take(
            base + np.where(j < length - 1, position(j), k), axis=0
        )
        return picked

    p1 = point((length - 1) // 2)
    segs = np.empty((c, 2, 2, 2))  # per track: (p0, p1), (p1, current)
    segs[:, 0, 0] = point(np.zeros(c, dtype=np.int64))
    segs[:, 0, 1] = p1
    segs[:, 1, 0] = p1
    segs[:, 1, 1] = current
    wanted = np.empty((c, 2), dtype=bool)
    np.greater_equal(length, 3, out=wanted[:, 0])
    np.greater_equal(length, 2, out=wanted[:, 1])
    kept: NDArray[np.float64] = segs.reshape(-1, 2, 2).take(np.flatnonzero(wanted), axis=0)
    return kept


def _status_lut() -> NDArray[np.float64]:
    """``(256, 4)`` marker colour of every ``uint8`` status (read-only, built once)."""
    lut = np.tile(np.array(UNKNOWN_STATUS_RGBA), (256, 1))
    for value, rgba in STATUS_RGBA.items():
        lut[value] = rgba
    lut.setflags(write=False)
    return lut


def _status_rgba(status: NDArray[np.uint8]) -> NDArray[np.float64]:
    """``(N, 4)`` marker colours of the statuses (the builder's table, magenta if unknown)."""
    return _status_lut()[np.asarray(status, dtype=np.uint8)]
