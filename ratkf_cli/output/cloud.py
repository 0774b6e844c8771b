"""The ``sensor_msgs/msg/PointCloud2`` of a map (``/ratkf/<m>/cloud``, ``map_cloud``).

Its point data is one numpy array already, so it is built as a rosbags message and
serialised by rosbags (the other per-image messages have CDR encoders,
:mod:`ratkf_cli.output.cdr`).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.output.conventions import header_msg
from ratkf_cli.output.style import (
    CLOUD_ALPHA_CONVERGED,
    CLOUD_ALPHA_NOT_CONVERGED,
    STATUS_RGBA,
    UNKNOWN_STATUS_RGBA,
)

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["CLOUD_DTYPE", "cloud", "cloud_rgba"]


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
        header=header_msg(typestore, stamp_ns, world_frame),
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
    lut = _status_rgb_lut()
    alpha = np.where(
        np.asarray(converged, dtype=bool),
        np.uint32(round(CLOUD_ALPHA_CONVERGED * 255)),
        np.uint32(round(CLOUD_ALPHA_NOT_CONVERGED * 255)),
    )
    return lut[np.asarray(status, dtype=np.uint8)] | (alpha.astype(np.uint32) << np.uint32(24))
