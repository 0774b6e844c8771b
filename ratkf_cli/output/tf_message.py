"""The output's ``/tf`` message: the links :mod:`ratkf_cli.sync.tf_output` chose.

:func:`tf_links_message` builds the ``tf2_msgs/msg/TFMessage`` with rosbags (the reference);
:func:`tf_links_cdr` writes the same bytes directly (the writer's path, as in
:mod:`ratkf_cli.output.cdr`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ratkf_cli.logio.records import StaticTransform
from ratkf_cli.output.cdr_layout import POSE_F64, U32, CdrStream
from ratkf_cli.output.conventions import header_msg, split_stamp_ns

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["finite_links", "tf_links_cdr", "tf_links_message"]


def finite_links(links: Sequence[StaticTransform]) -> list[StaticTransform]:
    """The links whose translation and quaternion are finite."""
    return [
        lk for lk in links if np.isfinite(lk.translation).all() and np.isfinite(lk.quat_xyzw).all()
    ]


def tf_links_message(typestore: Typestore, stamp_ns: int, links: Sequence[StaticTransform]) -> Any:
    """Build a ``tf2_msgs/msg/TFMessage`` with one ``TransformStamped`` per link.

    Args:
        typestore: the output type store.
        stamp_ns: header stamp of every transform, ns.
        links: ``parent <- child`` links (translation ``(3,)`` m, ``quat_xyzw`` ``(4,)``);
            non-finite ones are left out.
    """
    types = typestore.types
    transforms = []
    for lk in finite_links(links):
        x, y, z = (float(v) for v in lk.translation)
        qx, qy, qz, qw = (float(v) for v in lk.quat_xyzw)
        transforms.append(
            types["geometry_msgs/msg/TransformStamped"](
                header=header_msg(typestore, stamp_ns, lk.parent),
                child_frame_id=lk.child,
                transform=types["geometry_msgs/msg/Transform"](
                    translation=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
                    rotation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                ),
            )
        )
    return types["tf2_msgs/msg/TFMessage"](transforms=transforms)


def tf_links_cdr(stamp_ns: int, links: Sequence[StaticTransform]) -> bytes:
    """CDR bytes of :func:`tf_links_message` (same arguments but the type store).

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
