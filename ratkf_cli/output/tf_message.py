"""The output's ``/tf`` message: the links :mod:`ratkf_cli.sync.tf_output` chose.

:func:`tf_links_cdr` writes the ``tf2_msgs/msg/TFMessage`` directly (the writer's path, as
in :mod:`ratkf_cli.output.cdr`); ``tf_links_message`` of ``tests/output/reference_messages.py``
builds it with rosbags, the byte-for-byte reference.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ratkf_cli.logio.records import StaticTransform
from ratkf_cli.output.cdr_layout import POSE_F64, U32, CdrStream
from ratkf_cli.output.conventions import split_stamp_ns

__all__ = ["finite_links", "tf_links_cdr"]


def finite_links(links: Sequence[StaticTransform]) -> list[StaticTransform]:
    """The links whose translation and quaternion are finite."""
    return [
        lk for lk in links if np.isfinite(lk.translation).all() and np.isfinite(lk.quat_xyzw).all()
    ]


def tf_links_cdr(stamp_ns: int, links: Sequence[StaticTransform]) -> bytes:
    """CDR bytes of a ``tf2_msgs/msg/TFMessage`` with one ``TransformStamped`` per finite
    link (``parent <- child``, translation ``(3,)`` m, ``quat_xyzw`` ``(4,)``), all stamped
    ``stamp_ns`` (ns).

    Raises:
        StampRangeError: the stamp does not fit ``builtin_interfaces/Time``.
    """
    sec, nanosec = split_stamp_ns(stamp_ns)
    kept = finite_links(links)
    out = CdrStream()
    out.put(U32.pack(len(kept)), 4)
    for lk in kept:
        out.header(sec, nanosec, lk.parent)
        out.string(lk.child)
        values = [float(v) for v in lk.translation] + [float(v) for v in lk.quat_xyzw]
        out.put(POSE_F64.pack(*values), 8)
    return out.getvalue()
