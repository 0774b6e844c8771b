"""Builders of the output messages (rosbags message objects) from plain numpy records.

Every builder is a pure function: numpy records in, a rosbags message object (of the
output type store, :func:`ratkf_cli.output.typestore.output_typestore`) out, plus the
number of rows left out because a value was not finite. Nothing here writes a file.

Conventions (see ``formats/README.md``):

* time: an ``int`` of nanoseconds since the Unix epoch, split into
  ``builtin_interfaces/Time`` ``sec`` (int32) and ``nanosec`` (uint32, ``0 … 999 999 999``);
* pixels: the records use OpenCV's convention (the centre of the top-left pixel is
  ``(0, 0)``); Foxglove annotations use the top-left *corner* of the top-left pixel, so
  :func:`track_annotations` adds ``0.5`` px to both coordinates;
* no NaN or infinity is ever written: a landmark (or update) with a non-finite value is
  left out of the message and counted.
"""

from __future__ import annotations

import functools
import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.records import (
    STATUS_DIVERGED,
    STATUS_LOST,
    STATUS_TRACKED,
    FrameCounts,
    LandmarkTable,
    UpdateBatch,
)
from ratkf_cli.health.verdict import LEVELS, Health

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

    from ratkf_cli.geometry.pose import CameraPose

__all__ = [
    "CLOUD_DTYPE",
    "CONVERGED_SIGMA_FRACTION",
    "StampRangeError",
    "DIVERGED_ERROR_FRACTION",
    "DIVERGED_WARN_FRACTION",
    "ELLIPSOID_SIGMAS",
    "MAX_STAMP_NS",
    "camera_pose_stamped",
    "cloud",
    "cloud_rgba",
    "converged_mask",
    "diagnostic_status_level",
    "diagnostic_statuses",
    "diagnostics_array",
    "ellipsoid_geometry",
    "ellipsoid_markers",
    "finite_landmark_mask",
    "finite_update_mask",
    "frame_diagnostics",
    "frame_means",
    "landmark_array",
    "marker_ids",
    "rotation_quat_xyzw",
    "split_stamp_ns",
    "tail_polylines",
    "tf_message",
    "track_annotations",
    "validate_method_name",
]

#: Largest stamp that fits ``builtin_interfaces/Time`` (int32 seconds), ns (exclusive).
MAX_STAMP_NS = 2**31 * 1_000_000_000

#: The ellipsoids are drawn at this many standard deviations (scale = diameter = 2·3·√λ).
ELLIPSOID_SIGMAS = 3.0

#: ``/diagnostics`` level thresholds on the diverged fraction of landmarks:
#: ``OK`` below :data:`DIVERGED_WARN_FRACTION`, ``WARN`` from it, ``ERROR`` from
#: :data:`DIVERGED_ERROR_FRACTION`.
DIVERGED_WARN_FRACTION = 0.05
DIVERGED_ERROR_FRACTION = 0.20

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

#: A landmark has converged, and is drawn as its 3σ ellipsoid, when its largest standard
#: deviation (``sigma``, in practice along the viewing ray) is at most this fraction of its
#: distance to the camera at the map's image. A fresh landmark (σ half its initial depth)
#: is far above it; the ellipsoid of a converged one is at most 12 % of its depth long.
CONVERGED_SIGMA_FRACTION = 0.02

_METHOD_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_\-]*")

# RGBA colours in [0, 1]: the status colours of the plots (evaluation/plots.py).
_STATUS_RGBA: dict[int, tuple[float, float, float, float]] = {
    STATUS_TRACKED: (0x1A / 255, 0x9E / 255, 0x1A / 255, 0.45),  # green #1a9e1a
    STATUS_LOST: (0x7F / 255, 0x7F / 255, 0x7F / 255, 0.30),  # grey #7f7f7f
    STATUS_DIVERGED: (0xD6 / 255, 0x20 / 255, 0x20 / 255, 0.60),  # red #d62020
}
#: Cloud point opacity of a converged landmark and of one not converged yet (faded).
_CLOUD_ALPHA_CONVERGED = 1.0
_CLOUD_ALPHA_NOT_CONVERGED = 0.35
_UNKNOWN_STATUS_RGBA = (1.00, 0.00, 1.00, 0.60)  # magenta: a status value outside STATUS_*
_TRACK_OLD_RGBA = (0.00, 1.00, 0.00, 1.00)  # green: a track seen before
_TRACK_NEW_RGBA = (1.00, 0.85, 0.00, 1.00)  # yellow: a track born at this image
_TAIL_RGBA = (0.00, 0.75, 1.00, 0.90)  # light blue
_TRACK_POINT_PX = 4.0  # point diameter on the image, px
_TAIL_THICKNESS_PX = 1.5  # tail stroke, px
_PIXEL_CORNER_OFFSET = 0.5  # OpenCV pixel centre (0,0) -> Foxglove top-left corner origin


class StampRangeError(ValueError):
    """A stamp that ``builtin_interfaces/Time`` cannot hold (negative or past 2038-01-19)."""


def validate_method_name(method: str) -> str:
    """Check that ``method`` can name the topics ``/ratkf/<method>/…``.

    Args:
        method: estimation method name, e.g. ``"idp-rational"``.

    Returns:
        ``method`` unchanged.

    Raises:
        ValueError: empty, or a character other than ASCII letters, digits, ``_`` and ``-``
            (a programming error: method names come from a fixed set).
    """
    if not _METHOD_RE.fullmatch(method):
        raise ValueError(f"method name {method!r} cannot name an output topic")
    return method


def split_stamp_ns(stamp_ns: int) -> tuple[int, int]:
    """Split a stamp into ``builtin_interfaces/Time`` fields.

    Args:
        stamp_ns: nanoseconds since the Unix epoch, ``0 <= stamp_ns <`` :data:`MAX_STAMP_NS`.

    Returns:
        ``(sec, nanosec)`` with ``stamp_ns == sec * 10**9 + nanosec``.

    Raises:
        StampRangeError: the stamp does not fit (negative or past 2038-01-19).
    """
    stamp_ns = int(stamp_ns)
    if not 0 <= stamp_ns < MAX_STAMP_NS:
        raise StampRangeError(f"stamp {stamp_ns!r} ns does not fit builtin_interfaces/Time")
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return sec, nanosec


def _time(typestore: Typestore, stamp_ns: int) -> Any:
    sec, nanosec = split_stamp_ns(stamp_ns)
    return typestore.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(typestore: Typestore, stamp_ns: int, frame_id: str) -> Any:
    return typestore.types["std_msgs/msg/Header"](
        stamp=_time(typestore, stamp_ns), frame_id=frame_id
    )


def _finite_or(value: float, default: float) -> float:
    value = float(value)
    return value if math.isfinite(value) else default


def _check_lengths(name: str, n: int, arrays: dict[str, NDArray[Any]]) -> None:
    for field, array in arrays.items():
        if array.shape[0] != n:
            raise ValueError(f"{name}.{field} has {array.shape[0]} rows, expected {n}")


def _all_finite(*arrays: NDArray[Any]) -> bool:
    """Whether every value of every array is finite (the fast path of the row masks).

    A finite sum means every term is finite (a NaN or an infinity makes any sum NaN or
    infinite); a sum that overflows only sends the caller to its row by row test.
    """
    total = 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for array in arrays:
            total += float(np.add.reduce(array, axis=None))
    return math.isfinite(total)


def finite_landmark_mask(table: LandmarkTable) -> NDArray[np.bool_]:
    """Rows of ``table`` whose every floating-point field is finite.

    Args:
        table: ``N`` landmarks.

    Returns:
        ``(N,)`` bool, ``True`` where position, covariance, first pixel, ``last_r`` and
        ``nis`` are all finite.

    Raises:
        ValueError: the table's arrays disagree in length (a programming error).
        StampRangeError: a ``first_stamp_ns`` does not fit ``builtin_interfaces/Time``.
    """
    n = len(table)
    _check_lengths(
        "LandmarkTable",
        n,
        {
            "positions_xyz": table.positions_xyz,
            "covariances": table.covariances,
            "status": table.status,
            "sightings": table.sightings,
            "updates": table.updates,
            "first_stamp_ns": table.first_stamp_ns,
            "first_uv": table.first_uv,
            "last_r": table.last_r,
            "nis": table.nis,
        },
    )
    stamps = np.asarray(table.first_stamp_ns, dtype=np.int64)
    if n and (stamps.min() < 0 or stamps.max() >= MAX_STAMP_NS):
        bad = stamps[(stamps < 0) | (stamps >= MAX_STAMP_NS)][0]
        raise StampRangeError(f"first_stamp {int(bad)!r} ns does not fit builtin_interfaces/Time")
    if _all_finite(table.positions_xyz, table.covariances, table.first_uv, table.last_r, table.nis):
        return np.ones(n, dtype=bool)
    return (
        np.isfinite(table.positions_xyz).all(axis=1)
        & np.isfinite(table.covariances.reshape(n, 9)).all(axis=1)
        & np.isfinite(table.first_uv).all(axis=1)
        & np.isfinite(table.last_r)
        & np.isfinite(table.nis)
    )


def landmark_array(
    typestore: Typestore,
    stamp_ns: int,
    world_frame: str,
    method: str,
    table: LandmarkTable,
    keep: NDArray[np.bool_] | None = None,
) -> tuple[Any, int]:
    """Build a ``ratkf_msgs/msg/LandmarkArray``.

    Args:
        typestore: the output type store.
        stamp_ns: image stamp (header stamp), ns.
        world_frame: frame of the positions, e.g. ``"odom"`` (header frame_id).
        method: estimation method name.
        table: ``N`` landmarks, positions in ``world_frame`` (m), covariances (m²).
        keep: ``(N,)`` result of :func:`finite_landmark_mask` when already computed.

    Returns:
        ``(message, dropped)``: the landmarks in table order, without the ``dropped`` rows
        that hold a non-finite value.
    """
    types = typestore.types
    landmark_cls: Any = types["ratkf_msgs/msg/Landmark"]
    point_cls: Any = types["geometry_msgs/msg/Point"]
    time_cls: Any = types["builtin_interfaces/msg/Time"]

    if keep is None:
        keep = finite_landmark_mask(table)
    idx = np.flatnonzero(keep)
    n = int(idx.size)
    covariances = np.ascontiguousarray(table.covariances[idx], dtype=np.float64).reshape(n, 9)
    first_sec, first_nsec = np.divmod(np.asarray(table.first_stamp_ns, dtype=np.int64)[idx], 10**9)
    # Python scalars up front: attribute access on numpy scalars is the slow part.
    rows = zip(
        table.ids[idx].tolist(),
        table.positions_xyz[idx].tolist(),
        table.status[idx].tolist(),
        table.sightings[idx].tolist(),
        table.updates[idx].tolist(),
        first_sec.tolist(),
        first_nsec.tolist(),
        table.first_uv[idx].tolist(),
        table.last_r[idx].tolist(),
        table.nis[idx].tolist(),
        strict=True,
    )
    landmarks = [
        landmark_cls(
            id=lid,
            position=point_cls(x=x, y=y, z=z),
            covariance=covariances[i],
            status=status,
            sightings=sightings,
            updates=updates,
            first_stamp=time_cls(sec=sec, nanosec=nsec),
            first_u=u,
            first_v=v,
            last_r=last_r,
            nis=nis,
        )
        for i, (lid, (x, y, z), status, sightings, updates, sec, nsec, (u, v), last_r, nis) in (
            enumerate(rows)
        )
    ]
    msg = types["ratkf_msgs/msg/LandmarkArray"](
        header=_header(typestore, stamp_ns, world_frame), method=method, landmarks=landmarks
    )
    return msg, len(table) - n


def finite_update_mask(batch: UpdateBatch) -> NDArray[np.bool_]:
    """Rows of ``batch`` whose every floating-point field is finite.

    Args:
        batch: ``M`` updates.

    Returns:
        ``(M,)`` bool.

    Raises:
        ValueError: the batch's arrays disagree in length (a programming error).
    """
    m = len(batch)
    _check_lengths(
        "UpdateBatch",
        m,
        {
            "innovation": batch.innovation,
            "nis": batch.nis,
            "r_dims": batch.r_dims,
            "r": batch.r,
            "depth_before": batch.depth_before,
            "depth_after": batch.depth_after,
            "sigma_depth": batch.sigma_depth,
            "flags": batch.flags,
        },
    )
    if _all_finite(
        batch.innovation,
        batch.nis,
        batch.r_dims,
        batch.r,
        batch.depth_before,
        batch.depth_after,
        batch.sigma_depth,
    ):
        return np.ones(m, dtype=bool)
    return (
        np.isfinite(batch.innovation).all(axis=1)
        & np.isfinite(batch.nis)
        & np.isfinite(batch.r_dims).all(axis=1)
        & np.isfinite(batch.r)
        & np.isfinite(batch.depth_before)
        & np.isfinite(batch.depth_after)
        & np.isfinite(batch.sigma_depth)
    )


def frame_diagnostics(
    typestore: Typestore,
    stamp_ns: int,
    camera_frame: str,
    method: str,
    counts: FrameCounts,
    batch: UpdateBatch,
) -> tuple[Any, int]:
    """Build a ``ratkf_msgs/msg/FrameDiagnostics``.

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        camera_frame: optical frame of the image (header frame_id).
        method: estimation method name.
        counts: the image's counts; a non-finite ``mean_nis`` is written as 0 and a
            non-finite ``mean_r`` as 1 (the values of "no update").
        batch: ``M`` updates (innovations in px, depths in m).

    Returns:
        ``(message, dropped)``: ``dropped`` counts the update rows left out for a
        non-finite value plus the means replaced although ``counts.updated > 0``.
    """
    types = typestore.types
    update_cls: Any = types["ratkf_msgs/msg/UpdateDiagnostics"]
    m = len(batch)
    idx = np.flatnonzero(finite_update_mask(batch))
    innovation = np.ascontiguousarray(batch.innovation[idx], dtype=np.float64)
    r_dims = np.ascontiguousarray(batch.r_dims[idx], dtype=np.float64)
    rows = zip(
        batch.landmark_ids[idx].tolist(),
        batch.nis[idx].tolist(),
        batch.r[idx].tolist(),
        batch.depth_before[idx].tolist(),
        batch.depth_after[idx].tolist(),
        batch.sigma_depth[idx].tolist(),
        batch.flags[idx].tolist(),
        strict=True,
    )
    updates = [
        update_cls(
            landmark_id=lid,
            innovation=innovation[i],
            nis=nis,
            r_dims=r_dims[i],
            r=r,
            depth_before=d0,
            depth_after=d1,
            sigma_depth=sd,
            flags=flags,
        )
        for i, (lid, nis, r, d0, d1, sd, flags) in enumerate(rows)
    ]
    mean_nis, mean_r, replaced = frame_means(counts)
    dropped = m - int(idx.size) + replaced
    msg = types["ratkf_msgs/msg/FrameDiagnostics"](
        header=_header(typestore, stamp_ns, camera_frame),
        method=method,
        tracked=int(counts.tracked),
        initialized=int(counts.initialized),
        updated=int(counts.updated),
        corrected=int(counts.corrected),
        rejected=int(counts.rejected),
        diverged_total=int(counts.diverged_total),
        mean_nis=mean_nis,
        mean_r=mean_r,
        updates=updates,
    )
    return msg, dropped


def frame_means(counts: FrameCounts) -> tuple[float, float, int]:
    """The ``mean_nis`` and ``mean_r`` written by :func:`frame_diagnostics`.

    Args:
        counts: the image's counts.

    Returns:
        ``(mean_nis, mean_r, replaced)``: a non-finite ``mean_nis`` becomes 0 and a
        non-finite ``mean_r`` 1 (the values of "no update"); ``replaced`` counts the
        means replaced although ``counts.updated > 0`` (with no update a NaN mean is
        expected, not an anomaly).
    """
    raw_nis, raw_r = float(counts.mean_nis), float(counts.mean_r)
    mean_nis, mean_r = _finite_or(raw_nis, 0.0), _finite_or(raw_r, 1.0)
    replaced = 0
    if int(counts.updated) > 0:
        replaced = int(not math.isfinite(raw_nis)) + int(not math.isfinite(raw_r))
    return mean_nis, mean_r, replaced


def ellipsoid_geometry(
    covariances: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Principal axes of ``N`` position covariances.

    Args:
        covariances: ``(N, 3, 3)`` covariances, m² (symmetrised here; negative eigenvalues
            from round-off are clamped to 0).

    Returns:
        ``(eigenvalues, quat_xyzw, sigma_max)``: ``(N, 3)`` eigenvalues (m², ascending),
        ``(N, 4)`` quaternions ``x y z w`` of the proper rotation (det +1) whose columns are
        the eigenvectors, and ``(N,)`` square root of the largest eigenvalue (m). With
        ``R`` the rotation, ``covariance = R diag(eigenvalues) Rᵀ``.
    """
    cov = np.asarray(covariances, dtype=np.float64)
    n = cov.shape[0]
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0)
    sym = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    eigenvalues, vectors = np.linalg.eigh(sym)
    eigenvalues = np.clip(eigenvalues, 0.0, None)
    # det = ±1 for the orthonormal eigenvector frames: the sign of the triple product is
    # the sign of det (and cheaper than LU)
    flip = _det3(vectors) < 0.0
    vectors[flip, :, 2] *= -1.0  # an eigenvector's sign is free: make the frame right-handed
    quat_xyzw = rotation_quat_xyzw(vectors)
    return eigenvalues, quat_xyzw, np.sqrt(eigenvalues[:, 2])


#: Largest |M Mᵀ − I| entry for which :func:`rotation_quat_xyzw` skips scipy's checks:
#: scipy keeps a matrix unchanged (no SVD projection) up to 1e-12, so below 1e-13 its
#: validated and unvalidated conversions give the same bits.
_ORTHONORMAL_TOL = 1e-13


def _det3(m: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(N,)`` determinants of ``(N, 3, 3)`` matrices (triple product of the columns)."""
    c0, c1, c2 = m[:, :, 0], m[:, :, 1], m[:, :, 2]
    cross = np.empty_like(c1)
    cross[:, 0] = c1[:, 1] * c2[:, 2] - c1[:, 2] * c2[:, 1]
    cross[:, 1] = c1[:, 2] * c2[:, 0] - c1[:, 0] * c2[:, 2]
    cross[:, 2] = c1[:, 0] * c2[:, 1] - c1[:, 1] * c2[:, 0]
    det: NDArray[np.float64] = np.einsum("ni,ni->n", c0, cross)
    return det


def rotation_quat_xyzw(matrices: NDArray[np.float64]) -> NDArray[np.float64]:
    """``Rotation.from_matrix(matrices).as_quat()``, bit for bit, without its overhead.

    scipy checks every matrix (determinant, orthonormality) and projects a matrix that is
    not orthonormal onto the nearest rotation. When every matrix is already a rotation to
    well within scipy's tolerance (eigenvector frames, pose rotations), the check is done
    here in two numpy operations and scipy converts with ``assume_valid=True``; any
    other input goes through scipy's full path.

    Args:
        matrices: ``(N, 3, 3)`` or ``(3, 3)`` rotation matrices.

    Returns:
        ``(N, 4)`` or ``(4,)`` quaternions ``x y z w`` (scipy's, not canonicalised).

    Raises:
        ValueError: a matrix with a non-positive determinant (scipy's error).
    """
    m = np.asarray(matrices, dtype=np.float64)
    if m.shape == (3, 3):  # one pose: Python floats beat numpy's per-call overhead
        a, b, c = m.tolist()
        gram = (
            a[0] * a[0] + a[1] * a[1] + a[2] * a[2] - 1.0,
            b[0] * b[0] + b[1] * b[1] + b[2] * b[2] - 1.0,
            c[0] * c[0] + c[1] * c[1] + c[2] * c[2] - 1.0,
            a[0] * b[0] + a[1] * b[1] + a[2] * b[2],
            a[0] * c[0] + a[1] * c[1] + a[2] * c[2],
            b[0] * c[0] + b[1] * c[1] + b[2] * c[2],
        )
        det = (
            a[0] * (b[1] * c[2] - b[2] * c[1])
            - a[1] * (b[0] * c[2] - b[2] * c[0])
            + a[2] * (b[0] * c[1] - b[1] * c[0])
        )
        valid = max(map(abs, gram)) <= _ORTHONORMAL_TOL and det > 0.0
    else:
        stack = m.reshape(-1, 3, 3)
        grams = np.matmul(stack, np.swapaxes(stack, 1, 2))
        grams[:, (0, 1, 2), (0, 1, 2)] -= 1.0
        valid = bool(np.abs(grams).max(initial=0.0) <= _ORTHONORMAL_TOL) and bool(
            (_det3(stack) > 0.0).all()
        )
    from scipy.spatial.transform import Rotation  # on first use: start-up time

    quat: NDArray[np.float64] = Rotation.from_matrix(m, assume_valid=valid).as_quat()
    return quat


def marker_ids(ids: NDArray[np.uint64]) -> NDArray[np.int32]:
    """Marker ids (int32) of landmark ids (uint64): the low 32 bits, two's complement.

    Args:
        ids: ``(N,)`` landmark ids.

    Returns:
        ``(N,)`` int32; ids ``2³¹ … 2³²-1`` become negative, ids from ``2³²`` wrap around
        (two landmarks share a marker id only if their ids differ by a multiple of 2³²).
    """
    return np.asarray(ids, dtype=np.uint64).astype(np.uint32).view(np.int32)


def cloud(
    typestore: Typestore,
    stamp_ns: int,
    world_frame: str,
    table: LandmarkTable,
    keep: NDArray[np.bool_],
    sigma_max: NDArray[np.float64],
    converged: NDArray[np.bool_] | None = None,
) -> tuple[Any, int]:
    """Build the ``sensor_msgs/msg/PointCloud2`` of a map (layout :data:`CLOUD_DTYPE`).

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        world_frame: frame of the points.
        table: ``N`` landmarks.
        keep: ``(N,)`` rows to consider (finite, from :func:`finite_landmark_mask`).
        sigma_max: ``(N,)`` square root of the largest covariance eigenvalue, m (only the
            ``keep`` rows are read).
        converged: ``(N,)`` rows drawn opaque (:func:`converged_mask`); the others are
            faded. ``None``: all opaque.

    Returns:
        ``(message, dropped)``: an unorganised cloud (height 1) of the kept rows whose
        values are also finite in float32; ``is_dense`` is therefore always true.
    """
    types = typestore.types
    field_cls: Any = types["sensor_msgs/msg/PointField"]
    with np.errstate(over="ignore", invalid="ignore"):  # overflow to inf is detected below
        positions32 = table.positions_xyz.astype(np.float32)
        sigma32 = np.where(keep, sigma_max, 0.0).astype(np.float32)
    keep32 = keep & np.isfinite(positions32).all(axis=1) & np.isfinite(sigma32)
    idx = np.flatnonzero(keep32)
    points = np.zeros(idx.size, dtype=CLOUD_DTYPE)
    points["x"] = positions32[idx, 0]
    points["y"] = positions32[idx, 1]
    points["z"] = positions32[idx, 2]
    points["id"] = np.asarray(table.ids, dtype=np.uint64)[idx].astype(np.uint32)
    points["sigma"] = sigma32[idx]
    points["status"] = table.status[idx]
    points["rgba"] = cloud_rgba(
        table.status[idx], np.ones(idx.size, dtype=bool) if converged is None else converged[idx]
    )
    fields = [
        field_cls(name=name, offset=offset, datatype=datatype, count=1)
        for name, offset, datatype in (
            ("x", 0, field_cls.FLOAT32),
            ("y", 4, field_cls.FLOAT32),
            ("z", 8, field_cls.FLOAT32),
            ("id", 12, field_cls.UINT32),
            ("sigma", 16, field_cls.FLOAT32),
            ("status", 20, field_cls.UINT8),
            ("rgba", 24, field_cls.UINT32),
        )
    ]
    msg = types["sensor_msgs/msg/PointCloud2"](
        header=_header(typestore, stamp_ns, world_frame),
        height=1,
        width=int(idx.size),
        fields=fields,
        is_bigendian=False,
        point_step=CLOUD_DTYPE.itemsize,
        row_step=CLOUD_DTYPE.itemsize * int(idx.size),
        data=points.view(np.uint8).reshape(-1),
        is_dense=True,
    )
    return msg, int(keep.sum()) - int(idx.size)


def converged_mask(
    positions_xyz: NDArray[np.float64],
    sigma_max: NDArray[np.float64],
    camera_center_w: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """Landmarks that have converged (:data:`CONVERGED_SIGMA_FRACTION`).

    Args:
        positions_xyz: ``(N, 3)`` landmark positions, world frame, m.
        sigma_max: ``(N,)`` square root of the largest covariance eigenvalue, m.
        camera_center_w: ``(3,)`` camera centre at the map's image, world frame, m.

    Returns:
        ``(N,)`` true where ``sigma_max ≤ fraction · |position − camera centre|`` (false for
        a non-finite row).
    """
    positions = np.asarray(positions_xyz, dtype=np.float64).reshape(-1, 3)
    centre = np.asarray(camera_center_w, dtype=np.float64).reshape(3)
    sigma = np.asarray(sigma_max, dtype=np.float64).reshape(-1)
    with np.errstate(invalid="ignore", over="ignore"):
        depth = np.sqrt(((positions - centre) ** 2).sum(axis=1))
        return np.asarray(sigma <= CONVERGED_SIGMA_FRACTION * depth, dtype=bool)


@functools.cache
def _status_rgb_lut() -> NDArray[np.uint32]:
    """``(256,)`` packed ``0x00RRGGBB`` status colour of every ``uint8`` value."""
    lut = np.zeros(256, dtype=np.uint32)
    for value in range(256):
        r, g, b, _ = _STATUS_RGBA.get(value, _UNKNOWN_STATUS_RGBA)
        lut[value] = (round(r * 255) << 16) | (round(g * 255) << 8) | round(b * 255)
    return lut


def cloud_rgba(status: NDArray[np.uint8], converged: NDArray[np.bool_]) -> NDArray[np.uint32]:
    """Packed ``0xAARRGGBB`` cloud colours: the status colour of the plots (tracked green,
    lost grey, diverged red, any other value magenta), opaque when ``converged``, faded
    otherwise (``(N,)`` in, ``(N,)`` out)."""
    lut = _status_rgb_lut()
    alpha = np.where(
        np.asarray(converged, dtype=bool),
        np.uint32(round(_CLOUD_ALPHA_CONVERGED * 255)),
        np.uint32(round(_CLOUD_ALPHA_NOT_CONVERGED * 255)),
    )
    return lut[np.asarray(status, dtype=np.uint8)] | (alpha.astype(np.uint32) << np.uint32(24))


def ellipsoid_markers(
    typestore: Typestore,
    stamp_ns: int,
    world_frame: str,
    method: str,
    table: LandmarkTable,
    keep: NDArray[np.bool_],
    eigenvalues: NDArray[np.float64],
    quat_xyzw: NDArray[np.float64],
) -> Any:
    """Build the ``visualization_msgs/msg/MarkerArray`` of 3σ covariance ellipsoids.

    The first marker is a ``DELETEALL`` (namespace ``method``) so ellipsoids of earlier
    maps vanish; then one ``SPHERE`` per kept landmark (the writer keeps the converged ones,
    :func:`converged_mask`; the others are faded points of the cloud): namespace ``method``, id
    :func:`marker_ids`, centre = position, orientation = eigenvector rotation, scale =
    diameters ``2·3·√λ`` (m) along the rotated x, y, z axes, colour by status (tracked
    green, lost grey, diverged red, any other value magenta), lifetime 0 (forever).

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        world_frame: frame of the markers.
        method: estimation method name (marker namespace).
        table: ``N`` landmarks.
        keep: ``(N,)`` rows to draw.
        eigenvalues: ``(N, 3)`` covariance eigenvalues, m² (from :func:`ellipsoid_geometry`).
        quat_xyzw: ``(N, 4)`` eigenvector rotations.

    Returns:
        The message (``1 + keep.sum()`` markers).
    """
    types = typestore.types
    marker_cls: Any = types["visualization_msgs/msg/Marker"]
    pose_cls: Any = types["geometry_msgs/msg/Pose"]
    point_cls: Any = types["geometry_msgs/msg/Point"]
    quat_cls: Any = types["geometry_msgs/msg/Quaternion"]
    vector_cls: Any = types["geometry_msgs/msg/Vector3"]
    rgba_cls: Any = types["std_msgs/msg/ColorRGBA"]
    header = _header(typestore, stamp_ns, world_frame)
    # Sub-messages every marker shares; the serialiser only reads them.
    lifetime = types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)
    texture = types["sensor_msgs/msg/CompressedImage"](
        header=header, format="", data=np.zeros(0, dtype=np.uint8)
    )
    mesh_file = types["visualization_msgs/msg/MeshFile"](
        filename="", data=np.zeros(0, dtype=np.uint8)
    )
    colours = {
        status: rgba_cls(r=r, g=g, b=b, a=a) for status, (r, g, b, a) in _STATUS_RGBA.items()
    }
    unknown_colour = rgba_cls(*_UNKNOWN_STATUS_RGBA)
    empty_pose = pose_cls(
        position=point_cls(x=0.0, y=0.0, z=0.0), orientation=quat_cls(x=0.0, y=0.0, z=0.0, w=1.0)
    )

    def marker(marker_id: int, type_: int, action: int, pose: Any, scale: Any, color: Any) -> Any:
        return marker_cls(
            header=header,
            ns=method,
            id=marker_id,
            type=type_,
            action=action,
            pose=pose,
            scale=scale,
            color=color,
            lifetime=lifetime,
            frame_locked=False,
            points=[],
            colors=[],
            texture_resource="",
            texture=texture,
            uv_coordinates=[],
            text="",
            mesh_resource="",
            mesh_file=mesh_file,
            mesh_use_embedded_materials=False,
        )

    markers = [
        marker(
            0,
            marker_cls.SPHERE,
            marker_cls.DELETEALL,
            empty_pose,
            vector_cls(x=0.0, y=0.0, z=0.0),
            unknown_colour,
        )
    ]
    idx = np.flatnonzero(keep)
    scale = (2.0 * ELLIPSOID_SIGMAS) * np.sqrt(eigenvalues[idx])
    rows = zip(
        marker_ids(table.ids[idx]).tolist(),
        table.positions_xyz[idx].tolist(),
        quat_xyzw[idx].tolist(),
        scale.tolist(),
        table.status[idx].tolist(),
        strict=True,
    )
    markers.extend(
        marker(
            mid,
            marker_cls.SPHERE,
            marker_cls.ADD,
            pose_cls(
                position=point_cls(x=px, y=py, z=pz),
                orientation=quat_cls(x=qx, y=qy, z=qz, w=qw),
            ),
            vector_cls(x=sx, y=sy, z=sz),
            colours.get(status, unknown_colour),
        )
        for mid, (px, py, pz), (qx, qy, qz, qw), (sx, sy, sz), status in rows
    )
    return types["visualization_msgs/msg/MarkerArray"](markers=markers)


def tail_polylines(
    raw_px: NDArray[np.float64], tails_px: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Each track's tail, thinned to at most three points, as line segments.

    A track's tail is its finite tail pixels (oldest → newest) then its current pixel
    (unless equal to the last of them); of its ``L`` points, the first, the middle
    (``(L − 1) // 2``) and the last are kept, so a tail of ``L ≥ 3`` points becomes two
    segments, of 2 points one, of fewer none.

    Args:
        raw_px: ``(M, 2)`` current pixels (finite), as drawn.
        tails_px: ``(M, K, 2)`` tail pixels, as drawn, NaN or inf where absent.

    Returns:
        ``(segments, per_track)``: ``(S, 2, 2)`` segment end points (``S`` = total) and
        ``(M,)`` segment count of each track, tracks in order.
    """
    m = raw_px.shape[0]
    segments: list[list[list[float]]] = []
    per_track = np.zeros(m, dtype=np.int64)
    for i in range(m):
        end = raw_px[i].tolist()
        finite = np.isfinite(tails_px[i]).all(axis=1)
        strip = tails_px[i][finite].tolist()
        if not strip or strip[-1] != end:
            strip.append(end)
        n = len(strip)
        if n < 2:
            continue
        picks = [strip[0], strip[(n - 1) // 2], strip[-1]] if n >= 3 else strip
        for a, b in zip(picks, picks[1:], strict=False):
            segments.append([a, b])
        per_track[i] = len(picks) - 1
    return np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2), per_track


def track_annotations(
    typestore: Typestore,
    stamp_ns: int,
    ids: NDArray[np.uint64],
    raw_px: NDArray[np.float32],
    tails_px: NDArray[np.float32],
    is_new: NDArray[np.bool_],
) -> tuple[Any, int]:
    """Build the ``foxglove_msgs/msg/ImageAnnotations`` of the tracked features.

    Three ``PointsAnnotation`` elements, compact (no per-point colours; about 50 bytes a
    track): a ``POINTS`` of the current pixels of the tracks seen before (green), a
    ``POINTS`` of the tracks born at this image (yellow), and one ``LINE_LIST`` of every
    tail (light blue), thinned to its first, middle and last points (:func:`tail_polylines`:
    the direction and bend of the recent motion at a fraction of the bytes). Every
    annotation's ``timestamp`` is the image stamp, which is how Foxglove pairs it with the
    image. Coordinates are shifted by +0.5 px (OpenCV centre → Foxglove corner origin).

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        ids: ``(M,)`` track ids (only their count is used).
        raw_px: ``(M, 2)`` current raw (distorted) pixels ``u, v``.
        tails_px: ``(M, K, 2)`` recent raw pixels, oldest → newest, NaN-padded at the start;
            a last entry equal to ``raw_px`` is not repeated.
        is_new: ``(M,)`` tracks born at this image.

    Returns:
        ``(message, dropped)``: ``dropped`` counts tracks without a finite current pixel.
    """
    types = typestore.types
    points_cls: Any = types["foxglove_msgs/msg/PointsAnnotation"]
    point2_cls: Any = types["foxglove_msgs/msg/Point2"]
    color_cls: Any = types["foxglove_msgs/msg/Color"]
    m = int(np.asarray(ids).shape[0])
    raw = np.asarray(raw_px, dtype=np.float64).reshape(m, 2)
    tails = np.asarray(tails_px, dtype=np.float64).reshape(m, -1, 2) if m else np.zeros((0, 0, 2))
    new = np.asarray(is_new, dtype=bool).reshape(m)
    stamp = _time(typestore, stamp_ns)
    clear = color_cls(r=0.0, g=0.0, b=0.0, a=0.0)

    keep = np.isfinite(raw).all(axis=1)
    current = raw[keep] + _PIXEL_CORNER_OFFSET
    segments, _ = tail_polylines(current, tails[keep] + _PIXEL_CORNER_OFFSET)

    def annotation(type_: int, xy: NDArray[np.float64], rgba: tuple[float, ...], px: float) -> Any:
        colour = color_cls(*rgba)
        return points_cls(
            timestamp=stamp,
            type=type_,
            points=[point2_cls(x=x, y=y) for x, y in xy.reshape(-1, 2).tolist()],
            outline_color=colour,
            outline_colors=[],
            fill_color=colour if type_ == points_cls.POINTS else clear,
            thickness=px,
        )

    annotations = [
        annotation(points_cls.POINTS, current[~new[keep]], _TRACK_OLD_RGBA, _TRACK_POINT_PX),
        annotation(points_cls.POINTS, current[new[keep]], _TRACK_NEW_RGBA, _TRACK_POINT_PX),
        annotation(points_cls.LINE_LIST, segments, _TAIL_RGBA, _TAIL_THICKNESS_PX),
    ]
    msg = types["foxglove_msgs/msg/ImageAnnotations"](circles=[], points=annotations, texts=[])
    return msg, m - int(keep.sum())


def _pose_parts(pose: CameraPose) -> tuple[list[float], list[float]] | None:
    center = np.asarray(pose.center_w, dtype=np.float64).reshape(3)
    rotation = np.asarray(pose.rotation_wc, dtype=np.float64).reshape(3, 3)
    if not (np.isfinite(center).all() and np.isfinite(rotation).all()):
        return None
    return center.tolist(), rotation_quat_xyzw(rotation).tolist()


def camera_pose_stamped(
    typestore: Typestore, stamp_ns: int, world_frame: str, pose: CameraPose
) -> Any | None:
    """Build the ``geometry_msgs/msg/PoseStamped`` of the camera optical frame.

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        world_frame: header frame_id.
        pose: camera pose (``rotation_wc`` camera → world, ``center_w`` in m).

    Returns:
        The message, or ``None`` when the pose holds a non-finite value.
    """
    parts = _pose_parts(pose)
    if parts is None:
        return None
    (x, y, z), (qx, qy, qz, qw) = parts
    types = typestore.types
    return types["geometry_msgs/msg/PoseStamped"](
        header=_header(typestore, stamp_ns, world_frame),
        pose=types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )


def tf_message(
    typestore: Typestore, stamp_ns: int, world_frame: str, camera_frame: str, pose: CameraPose
) -> Any | None:
    """Build the ``tf2_msgs/msg/TFMessage`` ``world_frame → camera_frame``.

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        world_frame: parent frame.
        camera_frame: child frame (the camera optical frame).
        pose: camera pose; translation = ``center_w`` (m), rotation = ``rotation_wc``.

    Returns:
        The message (one transform), or ``None`` when the pose holds a non-finite value.
    """
    parts = _pose_parts(pose)
    if parts is None:
        return None
    (x, y, z), (qx, qy, qz, qw) = parts
    types = typestore.types
    transform = types["geometry_msgs/msg/TransformStamped"](
        header=_header(typestore, stamp_ns, world_frame),
        child_frame_id=camera_frame,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
            rotation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )
    return types["tf2_msgs/msg/TFMessage"](transforms=[transform])


def diagnostic_status_level(diverged: int, total: int) -> int:
    """``diagnostic_msgs/DiagnosticStatus`` level of a method.

    Args:
        diverged: landmarks with ``STATUS_DIVERGED`` so far.
        total: landmarks created so far.

    Returns:
        ``OK`` (0) when the diverged fraction is below :data:`DIVERGED_WARN_FRACTION` (or
        there are no landmarks), ``WARN`` (1) from it, ``ERROR`` (2) from
        :data:`DIVERGED_ERROR_FRACTION`.
    """
    if total <= 0:
        return 0
    fraction = diverged / total
    if fraction >= DIVERGED_ERROR_FRACTION:
        return 2
    if fraction >= DIVERGED_WARN_FRACTION:
        return 1
    return 0


def diagnostics_array(
    typestore: Typestore,
    stamp_ns: int,
    image_topic: str,
    entries: Sequence[tuple[str, FrameCounts, int, int]],
    skipped: Mapping[str, int] | None = None,
    health: Mapping[str, Health] | None = None,
) -> Any:
    """Build the ``diagnostic_msgs/msg/DiagnosticArray`` of one image.

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        image_topic: input image topic (reported as key ``image_topic``).
        entries: per method ``(method, counts, landmarks_total, nonfinite_dropped)``:
            ``landmarks_total`` = landmarks created so far, ``nonfinite_dropped`` = rows
            left out of the method's messages so far for a non-finite value.
        skipped: input messages skipped so far, per reason; ``None`` writes no input status.
        health: the health verdict per method (the last image of a run carries it), or
            ``None``: see :func:`diagnostic_statuses`.

    Returns:
        The message: header frame_id empty, one status per method named ``ratkf/<method>``,
        level by :func:`diagnostic_status_level`, hardware_id ``ratkf``; then, with
        ``skipped``, a status ``ratkf/input`` (WARN when anything was skipped) whose values
        are the skip counts per reason.
    """
    types = typestore.types
    status_cls: Any = types["diagnostic_msgs/msg/DiagnosticStatus"]
    kv_cls: Any = types["diagnostic_msgs/msg/KeyValue"]
    statuses = [
        status_cls(
            level=level,
            name=name,
            message=message,
            hardware_id=hardware_id,
            values=[kv_cls(key=k, value=v) for k, v in values],
        )
        for level, name, message, hardware_id, values in diagnostic_statuses(
            image_topic, entries, skipped, health
        )
    ]
    return types["diagnostic_msgs/msg/DiagnosticArray"](
        header=_header(typestore, stamp_ns, ""), status=statuses
    )


def diagnostic_statuses(
    image_topic: str,
    entries: Sequence[tuple[str, FrameCounts, int, int]],
    skipped: Mapping[str, int] | None = None,
    health: Mapping[str, Health] | None = None,
) -> list[tuple[int, str, str, str, list[tuple[str, str]]]]:
    """The statuses of :func:`diagnostics_array` as plain values (same arguments).

    A method with a health verdict gets the worse of its divergence level and the
    verdict's (``warn`` = WARN, ``bad`` = ERROR), the verdict and its finding codes after
    the message, and the keys ``health`` (verdict), ``health/<code>`` (level and message
    of each finding) and ``health_json`` (the verdict as ``--json`` prints it).

    Returns:
        One ``(level, name, message, hardware_id, [(key, value), ...])`` per status, in
        message order.
    """
    statuses: list[tuple[int, str, str, str, list[tuple[str, str]]]] = []
    for method, counts, total, dropped in entries:
        diverged = int(counts.diverged_total)
        fraction = diverged / total if total > 0 else 0.0
        level = diagnostic_status_level(diverged, total)
        values = [
            ("image_topic", image_topic),
            ("tracked", str(int(counts.tracked))),
            ("initialized", str(int(counts.initialized))),
            ("updated", str(int(counts.updated))),
            ("corrected", str(int(counts.corrected))),
            ("rejected", str(int(counts.rejected))),
            ("diverged_total", str(diverged)),
            ("landmarks_total", str(int(total))),
            ("diverged_fraction", f"{fraction:.6g}"),
            ("mean_nis", f"{_finite_or(counts.mean_nis, 0.0):.6g}"),
            ("mean_r", f"{_finite_or(counts.mean_r, 1.0):.6g}"),
            ("nonfinite_dropped", str(int(dropped))),
        ]
        message = f"{diverged} of {total} landmarks diverged ({100.0 * fraction:.1f}%)"
        verdict = None if health is None else health.get(method)
        if verdict is not None:
            level = max(level, LEVELS.index(verdict.verdict))
            codes = ", ".join(f.code for f in verdict.findings)
            message += f"; health {verdict.verdict}" + (f" ({codes})" if codes else "")
            values.append(("health", verdict.verdict))
            values += [(f"health/{f.code}", f"{f.level}: {f.message}") for f in verdict.findings]
            values.append(("health_json", json.dumps(verdict.to_dict(), sort_keys=True)))
        statuses.append((level, f"ratkf/{method}", message, "ratkf", values))
    if skipped is not None:
        total_skipped = sum(skipped.values())
        statuses.append(
            (
                1 if total_skipped else 0,
                "ratkf/input",
                f"{total_skipped} input messages skipped",
                "ratkf",
                [(k, str(int(v))) for k, v in sorted(skipped.items())],
            )
        )
    return statuses
