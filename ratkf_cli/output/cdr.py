"""CDR encoders of the per-image output messages (a measured hot path).

The output writer serialises every message it writes at each image here, except the
``PointCloud2`` (:mod:`.cloud_cdr`): ``LandmarkArray``
(``/landmarks``, ``/map``), ``FrameDiagnostics`` (one ``UpdateDiagnostics`` per update),
``MarkerArray`` (``/ellipsoids``), ``ImageAnnotations`` (``/ratkf/tracks``), and the small
fixed ones ``PoseStamped`` (``/ratkf/camera_pose``), ``TFMessage`` (``/tf``) and
``DiagnosticArray`` (``/diagnostics``). Built as rosbags message objects, one Python
object per row, a 10,000-landmark map costs about 0.5 s per write (``benchmarks/``) and
even the fixed messages cost tens of microseconds each; the encoders here write the same
bytes with numpy structured arrays and ``struct`` in a fraction of that.

They are the narrow fast path of ``STYLE.md``: rosbags stays the reference. The builders
of :mod:`ratkf_cli.output.messages` keep building the message objects, and
``tests/output/test_cdr.py`` checks, on random inputs (empty arrays, odd and UTF-8 string
lengths, non-finite rows and poses, every alignment phase), that each encoder's bytes
equal ``serialize_cdr`` of the builder's message byte for byte;
``tests/output/test_write_frame_bytes.py`` checks whole frames written by the writer.

How: the fixed-size elements of a sequence (a ``Landmark``, an ``UpdateDiagnostics``, a
``Marker`` whose strings are shared by the whole array and whose sequences are empty) are
laid out by walking the type store's field definitions with the CDR rules (little
endian, each primitive aligned to its size counted from the end of the 4-byte
encapsulation header, strings as ``uint32`` length including the NUL then the bytes and
the NUL, sequences as a ``uint32`` count then the elements). The walk gives a numpy
structured dtype with explicit offsets for a block of elements (more than one when an
element's size moves the next one to another alignment phase); the columns are assigned
whole. The parts before a sequence (header, method, counts) and the fixed messages are
written piece by piece with the same rules (:class:`_Stream`).
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray
from rosbags.interfaces import Nodetype

from ratkf_cli.estimation.records import FrameCounts, LandmarkTable, UpdateBatch
from ratkf_cli.output import messages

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

#: CDR encapsulation header: plain CDR, little endian.
_CDR_LE_HEADER = b"\x00\x01\x00\x00"

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")  # builtin_interfaces/Time: sec int32, nanosec uint32
_ZEROS = tuple(b"\0" * i for i in range(8))
_POSE_F64 = struct.Struct("<7d")  # Point/Vector3 x y z, then Quaternion x y z w
_COUNTS = struct.Struct("<6I")  # FrameDiagnostics tracked … diverged_total
_MEANS = struct.Struct("<2d")  # FrameDiagnostics mean_nis, mean_r
_COLOUR = struct.Struct("<4d")  # foxglove_msgs/Color r g b a
_COLOUR_AND_F64 = struct.Struct("<5d")  # fill_color, then thickness

_BASE_DTYPES: dict[str, str] = {
    "bool": "u1",
    "byte": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "int64": "<i8",
    "uint64": "<u8",
    "float32": "<f4",
    "float64": "<f8",
}

_MAX_ALIGN = 8


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) & -size


class _Stream:
    """A little-endian CDR message written piece by piece (the small fixed parts).

    ``pos`` counts from the end of the encapsulation header, as the CDR alignment does.
    Each piece is aligned to the size of its first primitive; a piece must be laid out
    so that its own later primitives are aligned too (e.g. several ``float64`` after an
    8-aligned start, or ``uint32`` values only).
    """

    __slots__ = ("_parts", "pos")

    def __init__(self) -> None:
        self._parts: list[bytes] = [_CDR_LE_HEADER]
        self.pos = 0

    def put(self, data: bytes, align: int) -> None:
        """Append ``data`` after zero padding to a multiple of ``align`` (1, 2, 4 or 8)."""
        pad = -self.pos % align
        if pad:
            self._parts.append(_ZEROS[pad])
        self._parts.append(data)
        self.pos += pad + len(data)

    def string(self, text: str) -> None:
        """A ``string``: ``uint32`` length counting the NUL, the UTF-8 bytes, the NUL."""
        self.strings((text,))

    def strings(self, texts: Iterable[str]) -> None:
        """Consecutive ``string`` fields (:meth:`string`), in one call."""
        parts, pos, pack = self._parts, self.pos, _U32.pack
        for text in texts:
            raw = text.encode("utf-8")
            pad = -pos % 4
            if pad:
                parts.append(_ZEROS[pad])
            parts.append(pack(len(raw) + 1))
            parts.append(raw)
            parts.append(b"\0")
            pos += pad + len(raw) + 5
        self.pos = pos

    def header(self, sec: int, nanosec: int, frame_id: str) -> None:
        """A ``std_msgs/Header`` (``builtin_interfaces/Time`` then ``frame_id``)."""
        raw = frame_id.encode("utf-8")
        self.put(b"".join((_TIME.pack(sec, nanosec), _U32.pack(len(raw) + 1), raw, b"\0")), 4)

    def getvalue(self) -> bytes:
        """The message: encapsulation header and every piece."""
        return b"".join(self._parts)


class _Layout:
    """Offsets of every leaf field of one message element at a given stream position.

    ``leaves`` maps a dotted path (``pose.position.x``) to ``(dtype, offset)``, offsets
    relative to the stream start (the byte after the encapsulation header). Strings and
    empty-sequence counts are constants, kept in ``consts``; ``end`` is the position after
    the element.
    """

    def __init__(
        self, typestore: Typestore, msgtype: str, pos: int, strings: Mapping[str, str]
    ) -> None:
        self.leaves: dict[str, tuple[np.dtype[Any], int]] = {}
        self.consts: dict[str, Any] = {}
        self._typestore = typestore
        self._strings = strings
        self.end = self._walk(msgtype, pos, "")

    def _first_align(self, desc: Any) -> int:
        kind, detail = desc
        if kind == Nodetype.BASE:
            return 4 if detail[0] == "string" else np.dtype(_BASE_DTYPES[detail[0]]).itemsize
        if kind == Nodetype.NAME:
            return self._first_align(self._typestore.get_msgdef(detail).fields[0][1])
        if kind == Nodetype.ARRAY:
            return self._first_align(detail[0])
        return 4

    def _walk(self, msgtype: str, pos: int, prefix: str) -> int:
        for name, desc in self._typestore.get_msgdef(msgtype).fields:
            path = f"{prefix}{name}"
            kind, detail = desc[0], cast(Any, desc[1])
            if kind == Nodetype.BASE and detail[0] == "string":
                raw = self._strings.get(path, "").encode("utf-8") + b"\0"
                pos = _align(pos, 4)
                self.leaves[f"{path}#len"] = (np.dtype("<u4"), pos)
                self.consts[f"{path}#len"] = len(raw)
                self.leaves[f"{path}#bytes"] = (np.dtype(f"S{len(raw)}"), pos + 4)
                self.consts[f"{path}#bytes"] = raw
                pos += 4 + len(raw)
            elif kind == Nodetype.BASE:
                dtype = np.dtype(_BASE_DTYPES[detail[0]])
                pos = _align(pos, dtype.itemsize)
                self.leaves[path] = (dtype, pos)
                pos += dtype.itemsize
            elif kind == Nodetype.NAME:
                pos = self._walk(detail, pos, f"{path}.")
            elif kind == Nodetype.ARRAY:
                sub, count = detail
                if sub[0] != Nodetype.BASE or sub[1][0] == "string":
                    raise NotImplementedError(f"{msgtype}.{name}: only arrays of numbers")
                dtype = np.dtype(_BASE_DTYPES[sub[1][0]])
                pos = _align(pos, dtype.itemsize)
                self.leaves[path] = (np.dtype((dtype, (count,))), pos)
                pos += dtype.itemsize * count
            else:  # a sequence: only empty ones have a fixed size
                pos = _align(pos, 4)
                self.leaves[f"{path}#count"] = (np.dtype("<u4"), pos)
                self.consts[f"{path}#count"] = 0
                pos += 4
        return pos


class _Block:
    """Consecutive elements laid out as one numpy structured record.

    ``dtype`` has the fields ``"k/path"`` of the block's k-th element; ``stride`` is the
    byte distance to the next block, ``ends[k]`` the end of element k in the block.
    ``template`` is one block's bytes with the constants (strings, empty-sequence counts)
    in place and zero padding, copied into every block before the values are assigned.
    """

    def __init__(self, layouts: list[_Layout], start: int, stride: int) -> None:
        self.size = len(layouts)
        self.stride = stride
        self.ends = [layout.end - start for layout in layouts]
        self.paths = [p for p in layouts[0].leaves if p not in layouts[0].consts]
        self.consts = layouts[0].consts
        self.names = [[f"{k}/{path}" for path in self.paths] for k in range(self.size)]
        names, formats, offsets = [], [], []
        for k, layout in enumerate(layouts):
            for path, (dtype, offset) in layout.leaves.items():
                names.append(f"{k}/{path}")
                formats.append(dtype)
                offsets.append(offset - start)
        self.dtype = np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": stride}
        )
        template = np.zeros(1, dtype=self.dtype)
        for k in range(self.size):
            for path, value in self.consts.items():
                template[f"{k}/{path}"] = value
        self.template = template.view(np.uint8)

    def encode(
        self, n: int, values: Mapping[str, Any], first: int, *, padded: bool = False
    ) -> bytes:
        """Elements ``first … first + n - 1`` of ``values`` (scalars or rows), ``n ≥ 1``.

        ``padded``: keep the padding after the last element (more elements follow).
        """
        size = self.size
        n_blocks = -(-n // size)
        if self.consts:
            raw = np.empty((n_blocks, self.stride), dtype=np.uint8)
            raw[:] = self.template
        else:  # the template is all zeros (padding only)
            raw = np.zeros((n_blocks, self.stride), dtype=np.uint8)
        # frombuffer: the same view as raw.view(self.dtype), without its Python-level checks
        blocks = np.frombuffer(raw, dtype=self.dtype)
        if size == 1:
            self._assign_single(blocks, n, values, first)
        else:
            for k in range(size):
                rows = len(range(k, n, size))
                for path, name in zip(self.paths, self.names[k], strict=True):
                    value = values[path]
                    if getattr(value, "ndim", 0) == 0:  # a scalar (np.ndim costs ~0.5 µs)
                        blocks[name][:rows] = value
                    else:
                        blocks[name][:rows] = value[first + k : first + n : size]
        if padded:
            return raw.tobytes()
        last = n - 1
        return raw.reshape(-1)[: (last // size) * self.stride + self.ends[last % size]].tobytes()

    def _assign_single(
        self, blocks: NDArray[Any], n: int, values: Mapping[str, Any], first: int
    ) -> None:
        """Fill one-element blocks with elements ``first … first + n - 1`` of ``values``."""
        whole = first == 0
        for path, name in zip(self.paths, self.names[0], strict=True):
            value = values[path]
            if getattr(value, "ndim", 0) == 0 or (whole and len(value) == n):
                blocks[name] = value
            else:
                blocks[name] = value[first : first + n]


class _SequenceLayout:
    """Byte layout of ``n`` consecutive fixed-size elements of one message type.

    An element whose size is not a multiple of 8 moves the next one to another alignment
    phase, with other padding. The phases of the elements form a few ``head`` elements
    and then a cycle of ``period`` elements that repeats every ``stride`` bytes.
    """

    def __init__(
        self, typestore: Typestore, msgtype: str, start: int, strings: Mapping[str, str]
    ) -> None:
        probe = _Layout(typestore, msgtype, start, strings)
        item_align = probe._first_align((Nodetype.NAME, msgtype))
        if _align(start, item_align) != start:
            raise ValueError(f"{msgtype}: element start {start} is not aligned")
        layouts: list[_Layout] = []
        starts: list[int] = []
        pos = start
        while pos % _MAX_ALIGN not in [s % _MAX_ALIGN for s in starts]:
            starts.append(pos)
            layouts.append(_Layout(typestore, msgtype, pos, strings))
            pos = _align(layouts[-1].end, item_align)
        j = [s % _MAX_ALIGN for s in starts].index(pos % _MAX_ALIGN)
        self.start = start
        self.head = _Block(layouts[:j], start, starts[j] - start) if j else None
        self.cycle = _Block(layouts[j:], starts[j], pos - starts[j])

    def encode(self, n: int, values: Mapping[str, Any]) -> bytes:
        """The bytes of ``n`` elements: ``values[path]`` is a scalar or ``n`` rows.

        Raises:
            KeyError: a field has no value (a programming error).
        """
        if n == 0:
            return b""
        missing = set(self.cycle.paths) - values.keys()
        if missing:
            raise KeyError(f"no values for {sorted(missing)!r}")
        head = self.head
        if head is None:
            return self.cycle.encode(n, values, 0)
        if n <= head.size:
            return head.encode(n, values, 0)
        return head.encode(head.size, values, 0, padded=True) + self.cycle.encode(
            n - head.size, values, head.size
        )


@functools.cache
def _sequence_layout(
    typestore: Typestore, msgtype: str, start: int, strings: tuple[tuple[str, str], ...]
) -> _SequenceLayout:
    return _SequenceLayout(typestore, msgtype, start, dict(strings))


def _put_sequence(
    out: _Stream,
    typestore: Typestore,
    element_type: str,
    n: int,
    values: Mapping[str, Any],
    strings: Mapping[str, str] | None = None,
) -> None:
    """Append a sequence of ``n`` fixed-size ``element_type`` elements to ``out``: the
    ``uint32`` count, the padding to the first element, the elements."""
    out.put(_U32.pack(n), 4)
    if n == 0:
        return
    align = _element_align(typestore, element_type)
    layout = _sequence_layout(
        typestore,
        element_type,
        _align(out.pos, align),
        tuple(sorted((strings or {}).items())) if strings else (),
    )
    out.put(layout.encode(n, values), align)


@functools.cache
def _element_align(typestore: Typestore, element_type: str) -> int:
    probe = _Layout(typestore, element_type, 0, {})
    return probe._first_align((Nodetype.NAME, element_type))


# -- the messages -------------------------------------------------------------------------


def pose_messages_cdr(
    stamp_ns: int, world_frame: str, camera_frame: str, pose: CameraPose
) -> tuple[bytes, bytes] | None:
    """CDR bytes of :func:`ratkf_cli.output.messages.camera_pose_stamped` and
    :func:`ratkf_cli.output.messages.tf_message` (same values, one quaternion for both).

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
    parts = messages._pose_parts(pose)
    if parts is None:
        return None
    sec, nanosec = messages.split_stamp_ns(stamp_ns)
    values = _POSE_F64.pack(*parts[0], *parts[1])  # x y z, qx qy qz qw
    stamped = _Stream()
    stamped.header(sec, nanosec, world_frame)
    stamped.put(values, 8)
    tf = _Stream()
    tf.put(_U32.pack(1), 4)  # one TransformStamped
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
    """CDR bytes of :func:`ratkf_cli.output.messages.diagnostics_array` (same arguments
    but the type store).

    Returns:
        The bytes, equal to ``serialize_cdr`` of the builder's message.

    Raises:
        StampRangeError: the stamp does not fit ``builtin_interfaces/Time``.
    """
    sec, nanosec = messages.split_stamp_ns(stamp_ns)
    statuses = messages.diagnostic_statuses(image_topic, entries, skipped, health)
    out = _Stream()
    out.header(sec, nanosec, "")
    out.put(_U32.pack(len(statuses)), 4)
    for level, name, message, hardware_id, values in statuses:
        out.put(bytes((level,)), 1)
        out.strings((name, message, hardware_id))
        out.put(_U32.pack(len(values)), 4)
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
    """CDR bytes of :func:`ratkf_cli.output.messages.landmark_array` (same arguments).

    Returns:
        ``(cdr, dropped)``, equal to ``serialize_cdr`` of the builder's message.

    Raises:
        StampRangeError: a stamp does not fit ``builtin_interfaces/Time``.
        ValueError: the table's arrays disagree in length (a programming error).
    """
    if keep is None:
        keep = messages.finite_landmark_mask(table)
    sec, nanosec = messages.split_stamp_ns(stamp_ns)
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
    out = _Stream()
    out.header(sec, nanosec, world_frame)
    out.string(method)
    _put_sequence(out, typestore, "ratkf_msgs/msg/Landmark", n, values)
    return out.getvalue(), total - n


def frame_diagnostics_cdr(
    typestore: Typestore,
    stamp_ns: int,
    camera_frame: str,
    method: str,
    counts: FrameCounts,
    batch: UpdateBatch,
) -> tuple[bytes, int]:
    """CDR bytes of :func:`ratkf_cli.output.messages.frame_diagnostics` (same arguments).

    Returns:
        ``(cdr, dropped)``, equal to ``serialize_cdr`` of the builder's message.

    Raises:
        StampRangeError: the stamp does not fit ``builtin_interfaces/Time``.
        ValueError: the batch's arrays disagree in length (a programming error).
    """
    keep = messages.finite_update_mask(batch)
    sec, nanosec = messages.split_stamp_ns(stamp_ns)
    mean_nis, mean_r, replaced = messages.frame_means(counts)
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
    out = _Stream()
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
    _put_sequence(out, typestore, "ratkf_msgs/msg/UpdateDiagnostics", n, values)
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
    """CDR bytes of :func:`ratkf_cli.output.messages.ellipsoid_markers` (same arguments).

    Returns:
        The bytes, equal to ``serialize_cdr`` of the builder's message.
    """
    marker_cls: Any = typestore.types["visualization_msgs/msg/Marker"]
    sec, nanosec = messages.split_stamp_ns(stamp_ns)
    idx = np.flatnonzero(keep)
    n = int(idx.size) + 1  # the DELETEALL marker first
    scale = np.zeros((n, 3))
    scale[1:] = (2.0 * messages.ELLIPSOID_SIGMAS) * np.sqrt(eigenvalues.take(idx, axis=0))
    positions = np.zeros((n, 3))
    positions[1:] = table.positions_xyz.take(idx, axis=0)
    quat = np.zeros((n, 4))
    quat[0, 3] = 1.0
    quat[1:] = quat_xyzw.take(idx, axis=0)
    ids = np.zeros(n, dtype=np.int32)
    ids[1:] = messages.marker_ids(table.ids.take(idx))
    action = np.full(n, marker_cls.ADD, dtype=np.int32)
    action[0] = marker_cls.DELETEALL
    rgba = _status_rgba(table.status.take(idx))
    colours = np.empty((n, 4))
    colours[0] = messages._UNKNOWN_STATUS_RGBA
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
    out = _Stream()
    _put_sequence(out, typestore, "visualization_msgs/msg/Marker", n, values, strings)
    return out.getvalue()


def track_annotations_cdr(
    typestore: Typestore,
    stamp_ns: int,
    ids: NDArray[np.uint64],
    raw_px: NDArray[np.float32],
    tails_px: NDArray[np.float32],
    is_new: NDArray[np.bool_],
) -> tuple[bytes, int]:
    """CDR bytes of :func:`ratkf_cli.output.messages.track_annotations` (same arguments).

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
    sec, nanosec = messages.split_stamp_ns(stamp_ns)
    cls: Any = typestore.types["foxglove_msgs/msg/PointsAnnotation"]
    m = int(np.asarray(ids).shape[0])
    raw = np.asarray(raw_px, dtype=np.float64).reshape(m, 2)
    tails = np.asarray(tails_px, dtype=np.float64).reshape(m, -1, 2) if m else np.zeros((0, 0, 2))
    new = np.asarray(is_new, dtype=bool).reshape(m)
    keep = np.isfinite(raw[:, 0]) & np.isfinite(raw[:, 1])
    offset = messages._PIXEL_CORNER_OFFSET
    current = raw[keep] + offset
    segments = _tail_segments(current, tails[keep] + offset)
    new = new[keep]
    out = _Stream()
    out.put(_U32.pack(0), 4)  # circles
    out.put(_U32.pack(3), 4)  # points: three annotations
    clear = (0.0, 0.0, 0.0, 0.0)
    for type_, xy, rgba, fill, px in (
        (cls.POINTS, current[~new], messages._TRACK_OLD_RGBA, None, messages._TRACK_POINT_PX),
        (cls.POINTS, current[new], messages._TRACK_NEW_RGBA, None, messages._TRACK_POINT_PX),
        (cls.LINE_LIST, segments, messages._TAIL_RGBA, clear, messages._TAIL_THICKNESS_PX),
    ):
        flat = np.ascontiguousarray(xy, dtype="<f8").reshape(-1)
        out.put(_TIME.pack(sec, nanosec), 4)
        out.put(bytes((type_,)), 1)
        out.put(_U32.pack(flat.size // 2), 4)
        out.put(flat.tobytes(), 8)
        out.put(_COLOUR.pack(*rgba), 8)
        out.put(_U32.pack(0), 4)  # outline_colors: none
        out.put(_COLOUR_AND_F64.pack(*(rgba if fill is None else fill), px), 8)
    out.put(_U32.pack(0), 4)  # texts
    return out.getvalue(), m - int(keep.sum())


def _tail_segments(current: NDArray[np.float64], tails: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(S, 2, 2)`` segments of :func:`ratkf_cli.output.messages.tail_polylines`, for
    every track at once (``current`` ``(C, 2)``, ``tails`` ``(C, K, 2)``, both as drawn)."""
    c, k = tails.shape[0], tails.shape[1]
    finite = np.isfinite(tails).all(axis=2)
    order = np.argsort(~finite, axis=1, kind="stable")  # finite entries first, in order
    packed = np.take_along_axis(tails, order[:, :, None], axis=1)
    n = finite.sum(axis=1)
    rows = np.arange(c)
    if k:
        last = packed[rows, np.maximum(n - 1, 0)]
        same = (n > 0) & (last == current).all(axis=1)
    else:
        same = np.zeros(c, dtype=bool)
    length = n + ~same  # points of the full tail, the current pixel last
    ext = np.concatenate([packed, current[:, None]], axis=1)

    def point(j: NDArray[np.int64]) -> NDArray[np.float64]:
        picked: NDArray[np.float64] = ext[rows, np.where(j < length - 1, j, k)]
        return picked

    p0, p1, p2 = point(np.zeros(c, dtype=np.int64)), point((length - 1) // 2), current
    segs = np.stack([np.stack([p0, p1], axis=1), np.stack([p1, p2], axis=1)], axis=1)
    kept: NDArray[np.float64] = segs[np.stack([length >= 3, length >= 2], axis=1)]
    return kept


def _status_lut() -> NDArray[np.float64]:
    """``(256, 4)`` marker colour of every ``uint8`` status (read-only, built once)."""
    lut = np.tile(np.array(messages._UNKNOWN_STATUS_RGBA), (256, 1))
    for value, rgba in messages._STATUS_RGBA.items():
        lut[value] = rgba
    lut.setflags(write=False)
    return lut


def _status_rgba(status: NDArray[np.uint8]) -> NDArray[np.float64]:
    """``(N, 4)`` marker colours of the statuses (the builder's table, magenta if unknown)."""
    return _status_lut()[np.asarray(status, dtype=np.uint8)]
