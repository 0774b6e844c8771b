"""The ``sensor_msgs/msg/PointCloud2`` of a map (``/ratkf/<m>/cloud``, ``map_cloud``).

Every image writes one cloud per method (the landmarks retired there, a dozen points or
so); built as rosbags objects (seven ``PointField`` objects, a header) such a small cloud
cost more than all its points. :func:`cloud_points` lays the points out
(:data:`CLOUD_DTYPE`) and :func:`cloud_cdr` writes the message around them with the CDR
rules, its constant part (the field list) built once. rosbags stays the reference:
``tests/output/test_cloud_cdr.py`` checks the bytes against ``serialize_cdr`` of the
rosbags builder in ``tests/output/reference_messages.py``.
"""

from __future__ import annotations

import functools
import struct

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.output.conventions import split_stamp_ns
from ratkf_cli.output.style import (
    CLOUD_ALPHA_CONVERGED,
    CLOUD_ALPHA_NOT_CONVERGED,
    STATUS_RGBA,
    UNKNOWN_STATUS_RGBA,
)

__all__ = [
    "CLOUD_DTYPE",
    "cloud_alpha",
    "cloud_cdr",
    "cloud_points",
    "cloud_records",
    "cloud_rgba",
]


#: Layout of one ``/ratkf/<m>/cloud`` point (little endian, 28 bytes, 3 zero pad bytes
#: after ``status``). ``sigma`` is the square root of the largest covariance eigenvalue
#: (m); ``id`` is the landmark id modulo 2³²; ``rgba`` the display colour packed
#: ``0xAARRGGBB`` (Foxglove's and RViz's packed-colour convention, :func:`cloud_rgba`).
CLOUD_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "id", "sigma", "status", "rgba"],
        "formats": ["<f4", "<f4", "<f4", "<u4", "<f4", "u1", "<u4"],
        "offsets": [0, 4, 8, 12, 16, 20, 24],
        "itemsize": 28,
    }
)


@functools.cache
def _status_rgb_lut() -> NDArray[np.uint32]:
    """``(256,)`` packed ``0x00RRGGBB`` status colour of every ``uint8`` value."""
    lut = np.zeros(256, dtype=np.uint32)
    for value in range(256):
        r, g, b, _ = STATUS_RGBA.get(value, UNKNOWN_STATUS_RGBA)
        lut[value] = (round(r * 255) << 16) | (round(g * 255) << 8) | round(b * 255)
    return lut


def cloud_rgba(status: NDArray[np.uint8], converged: NDArray[np.bool_]) -> NDArray[np.uint32]:
    """Packed ``0xAARRGGBB`` cloud colours: the status colour of the plots (tracked green,
    lost grey, diverged red, any other value magenta), opaque when ``converged``, faded
    otherwise (``(N,)`` in, ``(N,)`` out)."""
    return _status_rgb_lut()[np.asarray(status, dtype=np.uint8)] | cloud_alpha(converged)


_CDR_LE_HEADER = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_HEADER_TIME = struct.Struct("<iII")  # stamp sec, nanosec, then frame_id's length
_HEIGHT_WIDTH = struct.Struct("<II")
_STEPS_COUNT = struct.Struct("<III")  # point_step, row_step, then data's length

#: ``(name, offset, PointField datatype)`` of the cloud's fields (see CLOUD_DTYPE).
_FIELDS = (
    ("x", 0, 7),  # FLOAT32
    ("y", 4, 7),
    ("z", 8, 7),
    ("id", 12, 6),  # UINT32
    ("sigma", 16, 7),
    ("status", 20, 2),  # UINT8
    ("rgba", 24, 6),
)


def _pad(pos: int, align: int) -> bytes:
    return b"\0" * (-pos % align)


@functools.cache
def _fields_cdr() -> bytes:
    """``fields`` (the sequence of ``PointField``) from a 4-aligned position: every
    primitive in it is at most 4 bytes, so the bytes do not depend on that position."""
    parts, pos = [_U32.pack(len(_FIELDS))], 4
    for name, offset, datatype in _FIELDS:
        raw = name.encode("ascii") + b"\0"
        parts += [_pad(pos, 4), _U32.pack(len(raw)), raw]
        pos += len(parts[-3]) + 4 + len(raw)
        parts += [_pad(pos, 4), _U32.pack(offset), bytes((datatype,))]
        pos += len(parts[-3]) + 5
        parts += [_pad(pos, 4), _U32.pack(1)]  # count
        pos += len(parts[-2]) + 4
    return b"".join(parts)


def cloud_points(
    table: LandmarkTable,
    keep: NDArray[np.bool_],
    sigma_max: NDArray[np.float64],
    converged: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.uint8], int]:
    """The point data of a cloud of ``table``'s ``keep`` rows.

    Args:
        table: ``N`` landmarks.
        keep: ``(N,)`` rows to consider (finite, from :func:`finite_landmark_mask`).
        sigma_max: ``(N,)`` square root of the largest covariance eigenvalue, m (only the
            ``keep`` rows are read).
        converged: ``(N,)`` rows drawn opaque (:func:`converged_mask`); the others are
            faded. ``None``: all opaque.

    Returns:
        ``(data, dropped)``: the points as ``(28 P,)`` bytes (layout
        :data:`~ratkf_cli.output.CLOUD_DTYPE`) and the kept rows left out
        because a value is not finite in float32.
    """
    points, idx = cloud_records(table, keep, sigma_max)
    opaque = np.ones(idx.size, dtype=bool) if converged is None else converged.take(idx)
    points["rgba"] |= cloud_alpha(opaque)
    return points.view(np.uint8).reshape(-1), int(np.count_nonzero(keep)) - int(idx.size)


def cloud_records(
    table: LandmarkTable, keep: NDArray[np.bool_], sigma_max: NDArray[np.float64]
) -> tuple[NDArray[np.void], NDArray[np.intp]]:
    """``(points, rows)``: the :data:`CLOUD_DTYPE` records of :func:`cloud_points` with the
    status colour at alpha 0 (``(P,)``), and the ``(P,)`` rows of ``table`` they hold
    (arguments as :func:`cloud_points`)."""
    with np.errstate(over="ignore", invalid="ignore"):  # overflow to inf is detected below
        positions32 = table.positions_xyz.astype(np.float32)
        sigma32 = np.where(keep, sigma_max, 0.0).astype(np.float32)
    keep32 = keep & np.isfinite(positions32).all(axis=1) & np.isfinite(sigma32)
    idx = np.flatnonzero(keep32)
    points = np.zeros(idx.size, dtype=CLOUD_DTYPE)
    kept = positions32.take(idx, axis=0)
    points["x"] = kept[:, 0]
    points["y"] = kept[:, 1]
    points["z"] = kept[:, 2]
    points["id"] = np.asarray(table.ids, dtype=np.uint64).take(idx).astype(np.uint32)
    points["sigma"] = sigma32.take(idx)
    status = table.status.take(idx)
    points["status"] = status
    points["rgba"] = _status_rgb_lut()[status]
    return points, idx


def cloud_alpha(converged: NDArray[np.bool_]) -> NDArray[np.uint32]:
    """``(N,)`` the alpha byte of :func:`cloud_rgba` in place (``0xAA000000``)."""
    alpha = np.where(
        np.asarray(converged, dtype=bool),
        np.uint32(round(CLOUD_ALPHA_CONVERGED * 255)),
        np.uint32(round(CLOUD_ALPHA_NOT_CONVERGED * 255)),
    )
    return alpha.astype(np.uint32) << np.uint32(24)


def cloud_cdr(stamp_ns: int, world_frame: str, data: NDArray[np.uint8]) -> bytes:
    """CDR bytes of an unorganised cloud (height 1, ``is_dense``) in ``world_frame`` whose
    points are ``data`` (from :func:`cloud_points`, or several of them one after another).

    Raises:
        StampRangeError: the stamp does not fit ``builtin_interfaces/Time``.
    """
    sec, nanosec = split_stamp_ns(stamp_ns)
    frame = world_frame.encode("utf-8") + b"\0"
    step = CLOUD_DTYPE.itemsize
    width = data.size // step
    pos = 12 + len(frame)  # after the header
    head = _pad(pos, 4)
    pos += len(head) + 8 + len(_fields_cdr()) + 1  # height, width, fields, is_bigendian
    return b"".join(
        (
            _CDR_LE_HEADER,
            _HEADER_TIME.pack(sec, nanosec, len(frame)),
            frame,
            head,
            _HEIGHT_WIDTH.pack(1, width),
            _fields_cdr(),
            b"\0",  # is_bigendian
            _pad(pos, 4),
            _STEPS_COUNT.pack(step, step * width, data.size),
            np.ascontiguousarray(data).data,  # the points as they are: no copy before the join
            b"\x01",  # is_dense
        )
    )
