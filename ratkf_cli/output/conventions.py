"""Conventions every output message follows: stamps, frames, pixels, rotations.

See ``formats/README.md``:

* time: an ``int`` of nanoseconds since the Unix epoch, split into
  ``builtin_interfaces/Time`` ``sec`` (int32) and ``nanosec`` (uint32, ``0 … 999 999 999``)
  by :func:`split_stamp_ns`; a stamp that does not fit raises :class:`StampRangeError`;
* pixels: the records use OpenCV's convention (the centre of the top-left pixel is
  ``(0, 0)``); Foxglove annotations use the top-left *corner* of the top-left pixel, so
  the track annotations add :data:`PIXEL_CORNER_OFFSET` to both coordinates;
* rotations: quaternions ``x y z w`` as scipy gives them (:func:`rotation_quat_xyzw`);
* no NaN or infinity is ever written: a landmark (or update, or pose) with a non-finite
  value is left out of its message and counted (:mod:`ratkf_cli.output.finite_rows`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

    from ratkf_cli.geometry.pose import CameraPose

__all__ = [
    "MAX_STAMP_NS",
    "PIXEL_CORNER_OFFSET",
    "StampRangeError",
    "det3",
    "header_msg",
    "pose_parts",
    "rotation_quat_xyzw",
    "split_stamp_ns",
    "time_msg",
]


#: Largest stamp that fits ``builtin_interfaces/Time`` (int32 seconds), ns (exclusive).
MAX_STAMP_NS = 2**31 * 1_000_000_000


#: Added to OpenCV pixel coordinates (centre of the top-left pixel ``(0, 0)``) to get
#: Foxglove's (top-left corner of the top-left pixel ``(0, 0)``), px.
PIXEL_CORNER_OFFSET = 0.5


class StampRangeError(ValueError):
    """A stamp that ``builtin_interfaces/Time`` cannot hold (negative or past 2038-01-19)."""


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


def time_msg(typestore: Typestore, stamp_ns: int) -> Any:
    """The ``builtin_interfaces/msg/Time`` of ``stamp_ns`` (ns; :func:`split_stamp_ns`)."""
    sec, nanosec = split_stamp_ns(stamp_ns)
    return typestore.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def header_msg(typestore: Typestore, stamp_ns: int, frame_id: str) -> Any:
    """The ``std_msgs/msg/Header`` of ``stamp_ns`` (ns) in ``frame_id``."""
    return typestore.types["std_msgs/msg/Header"](
        stamp=time_msg(typestore, stamp_ns), frame_id=frame_id
    )


#: Largest |M Mᵀ − I| entry for which :func:`rotation_quat_xyzw` skips scipy's checks:
#: scipy keeps a matrix unchanged (no SVD projection) up to 1e-12, so below 1e-13 its
#: validated and unvalidated conversions give the same bits.
_ORTHONORMAL_TOL = 1e-13


def det3(m: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(N,)`` determinants of ``(N, 3, 3)`` matrices (triple product of the columns)."""
    c0, c1, c2 = m[:, :, 0], m[:, :, 1], m[:, :, 2]
    cross = np.empty_like(c1)
    cross[:, 0] = c1[:, 1] * c2[:, 2] - c1[:, 2] * c2[:, 1]
    cross[:, 1] = c1[:, 2] * c2[:, 0] - c1[:, 0] * c2[:, 2]
    cross[:, 2] = c1[:, 0] * c2[:, 1] - c1[:, 1] * c2[:, 0]
    det: NDArray[np.float64] = np.einsum("ni,ni->n", c0, cross)
    return det


#: Flat indices (rows of ``M``, row-major) of the pairs of ``M Mᵀ``'s upper triangle:
#: rows 0·0, 1·1, 2·2, 0·1, 0·2, 1·2, three products each.
_GRAM_LEFT = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 0, 1, 2, 0, 1, 2, 3, 4, 5])
_GRAM_RIGHT = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 3, 4, 5, 6, 7, 8, 6, 7, 8])
_GRAM_IDENTITY = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])


def _gram_deviation(stack: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(N, 6)`` ``|M Mᵀ − I|`` (upper triangle) of ``(N, 3, 3)`` matrices, element-wise.

    Cheaper than a stacked ``matmul`` of 3×3 matrices; its round-off may differ from it
    in the last bit, which never matters: it only decides whether scipy validates, and
    scipy converts a matrix within its own tolerance (1e-12) unchanged either way.
    """
    flat = stack.reshape(-1, 9)
    products = flat.take(_GRAM_LEFT, axis=1)
    products *= flat.take(_GRAM_RIGHT, axis=1)
    gram = products[:, 0::3] + products[:, 1::3]
    gram += products[:, 2::3]
    gram -= _GRAM_IDENTITY
    return np.abs(gram, out=gram)


def rotation_quat_xyzw(
    matrices: NDArray[np.float64], *, right_handed: bool = False
) -> NDArray[np.float64]:
    """``Rotation.from_matrix(matrices).as_quat()``, bit for bit, without its overhead.

    scipy checks every matrix (determinant, orthonormality) and projects a matrix that is
    not orthonormal onto the nearest rotation. When every matrix is already a rotation to
    well within scipy's tolerance (eigenvector frames, pose rotations), the check is done
    here in two numpy operations and scipy converts with ``assume_valid=True``; any
    other input goes through scipy's full path.

    Args:
        matrices: ``(N, 3, 3)`` or ``(3, 3)`` rotation matrices.
        right_handed: the caller knows every determinant is positive (e.g. eigenvector
            frames whose sign it has just fixed with :func:`det3`): not tested again.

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
        valid = bool(_gram_deviation(stack).max(initial=0.0) <= _ORTHONORMAL_TOL) and (
            right_handed or bool((det3(stack) > 0.0).all())
        )
    from scipy.spatial.transform import Rotation  # on first use: start-up time

    quat: NDArray[np.float64] = Rotation.from_matrix(m, assume_valid=valid).as_quat()
    return quat


def pose_parts(pose: CameraPose) -> tuple[list[float], list[float]] | None:
    """``(centre [x, y, z] m, quaternion [x, y, z, w])`` of a camera pose (camera → world),
    or ``None`` when the pose holds a non-finite value (no pose message is written)."""
    center = np.asarray(pose.center_w, dtype=np.float64).reshape(3)
    rotation = np.asarray(pose.rotation_wc, dtype=np.float64).reshape(3, 3)
    if not (np.isfinite(center).all() and np.isfinite(rotation).all()):
        return None
    return center.tolist(), rotation_quat_xyzw(rotation).tolist()
