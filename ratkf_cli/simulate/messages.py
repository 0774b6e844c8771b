"""ROS 2 messages of the simulated log, built as ``rosbags`` typestore objects.

The builders take plain arrays and return message objects of the ROS 2 Humble typestore
(:data:`TYPESTORE`); the writers serialise them (CDR for every ROS 2 format).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_typestore

from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.transforms import RigidTransform

__all__ = [
    "TYPESTORE",
    "camera_info",
    "compressed_image",
    "depth_image",
    "mono8_image",
    "odometry",
    "stamp",
    "tf_message",
]

#: Typestore whose definitions every simulated message uses.
TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_T = TYPESTORE.types

_NS = 1_000_000_000


def stamp(stamp_ns: int) -> Any:
    """``builtin_interfaces/msg/Time`` for an integer nanosecond stamp."""
    sec, nanosec = divmod(int(stamp_ns), _NS)
    return _T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(stamp_ns: int, frame_id: str) -> Any:
    return _T["std_msgs/msg/Header"](stamp=stamp(stamp_ns), frame_id=frame_id)


def _vector3(xyz: NDArray[np.float64]) -> Any:
    x, y, z = (float(v) for v in xyz)
    return _T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _quaternion(q_xyzw: NDArray[np.float64]) -> Any:
    x, y, z, w = (float(v) for v in q_xyzw)
    return _T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def tf_message(stamp_ns: int, links: list[tuple[str, str, RigidTransform]]) -> Any:
    """``tf2_msgs/msg/TFMessage`` with one ``TransformStamped`` per ``(parent, child, T)``."""
    transforms = [
        _T["geometry_msgs/msg/TransformStamped"](
            header=_header(stamp_ns, parent),
            child_frame_id=child,
            transform=_T["geometry_msgs/msg/Transform"](
                translation=_vector3(tf.translation), rotation=_quaternion(tf.quat_xyzw)
            ),
        )
        for parent, child, tf in links
    ]
    return _T["tf2_msgs/msg/TFMessage"](transforms=transforms)


def odometry(
    stamp_ns: int,
    frame_id: str,
    child_frame_id: str,
    position: NDArray[np.float64],
    quat_xyzw: NDArray[np.float64],
    pose_covariance: NDArray[np.float64],
    linear: NDArray[np.float64],
    angular: NDArray[np.float64],
    twist_covariance: NDArray[np.float64],
) -> Any:
    """``nav_msgs/msg/Odometry``: pose in ``frame_id``, twist in ``child_frame_id``.

    Covariances are ``(6, 6)`` in ROS order (x y z rotX rotY rotZ), stored row-major.
    """
    x, y, z = (float(v) for v in position)
    pose = _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=x, y=y, z=z), orientation=_quaternion(quat_xyzw)
    )
    twist = _T["geometry_msgs/msg/Twist"](linear=_vector3(linear), angular=_vector3(angular))
    return _T["nav_msgs/msg/Odometry"](
        header=_header(stamp_ns, frame_id),
        child_frame_id=child_frame_id,
        pose=_T["geometry_msgs/msg/PoseWithCovariance"](
            pose=pose, covariance=np.asarray(pose_covariance, dtype=np.float64).reshape(36)
        ),
        twist=_T["geometry_msgs/msg/TwistWithCovariance"](
            twist=twist, covariance=np.asarray(twist_covariance, dtype=np.float64).reshape(36)
        ),
    )


def camera_info(stamp_ns: int, camera: CameraModel) -> Any:
    """``sensor_msgs/msg/CameraInfo``: ``d``, ``k``; ``r`` identity; ``p = [K | 0]``."""
    P = np.zeros((3, 4))
    P[:, :3] = camera.K
    roi = _T["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return _T["sensor_msgs/msg/CameraInfo"](
        header=_header(stamp_ns, camera.frame_id),
        height=camera.height,
        width=camera.width,
        distortion_model=camera.distortion_model,
        d=np.asarray(camera.D, dtype=np.float64).copy(),
        k=camera.K.reshape(9).copy(),
        r=np.eye(3).reshape(9),
        p=P.reshape(12),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def compressed_image(stamp_ns: int, frame_id: str, jpeg: bytes) -> Any:
    """``sensor_msgs/msg/CompressedImage`` holding grey JPEG bytes (``image_transport``'s
    format string for mono8)."""
    return _T["sensor_msgs/msg/CompressedImage"](
        header=_header(stamp_ns, frame_id),
        format="mono8; jpeg compressed mono8",
        data=np.frombuffer(jpeg, dtype=np.uint8),
    )


def depth_image(stamp_ns: int, frame_id: str, depth_m: NDArray[np.float32], encoding: str) -> Any:
    """``sensor_msgs/msg/Image`` depth (REP 118) from an ``(H, W)`` optical-axis depth, m.

    ``16UC1``: millimetres, rounded, 0 = no return (NaN or beyond 65.535 m); ``32FC1``:
    metres, NaN = no return. Little endian.
    """
    h, w = depth_m.shape
    if encoding == "16UC1":
        mm = np.rint(np.nan_to_num(depth_m, nan=0.0) * 1000.0)
        data = np.where((mm > 0) & (mm <= 65535), mm, 0).astype("<u2")
    elif encoding == "32FC1":
        data = np.asarray(depth_m, dtype="<f4")
    else:
        raise ValueError(f"unknown depth encoding {encoding!r}")
    return _T["sensor_msgs/msg/Image"](
        header=_header(stamp_ns, frame_id),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * data.itemsize,
        data=np.ascontiguousarray(data).view(np.uint8).reshape(-1),
    )


def mono8_image(stamp_ns: int, frame_id: str, image: NDArray[np.uint8]) -> Any:
    """``sensor_msgs/msg/Image`` with encoding ``mono8`` from an ``(H, W)`` uint8 array."""
    h, w = image.shape
    return _T["sensor_msgs/msg/Image"](
        header=_header(stamp_ns, frame_id),
        height=h,
        width=w,
        encoding="mono8",
        is_bigendian=0,
        step=w,
        data=np.ascontiguousarray(image).reshape(-1),
    )
