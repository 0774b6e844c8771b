"""Turn decoded ROS messages into ratkf records.

Each adapter takes a rosbags message object (ROS 1 and ROS 2 decode to the same ROS 2
shaped objects; ROS 1 ``K/D/P`` spellings are handled) and raises :class:`MessageError`
for a single bad message, which the pipeline counts and skips.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from rosbags.image import ImageConversionError, ImageError, message_to_cvimage

from ratkf_cli.errors import RatkfError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.logio.records import PoseSample, StaticTransform

__all__ = [
    "CAMERA_INFO_TYPES",
    "IMAGE_TYPES",
    "POSE_TYPES",
    "TF_TYPES",
    "MessageError",
    "camera_model_from_info",
    "gray_from_image",
    "pose_from_message",
    "stamp_ns",
    "transforms_from_tf",
]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo",)
POSE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)
TF_TYPES = ("tf2_msgs/msg/TFMessage",)


class MessageError(RatkfError):
    """One message that cannot be used; ``reason`` is a short key for the skip counters."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


def stamp_ns(msg: Any) -> int:
    """Header stamp of a message in nanoseconds."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def gray_from_image(msg: Any) -> NDArray[np.uint8]:
    """Decode ``sensor_msgs/Image`` or ``CompressedImage`` to an 8-bit grey ``(H, W)`` array.

    Raises:
        MessageError: unknown encoding, wrong data length, or undecodable JPEG/PNG.
    """
    if not hasattr(msg, "format"):
        expected = int(msg.height) * int(msg.step)
        if len(msg.data) != expected or int(msg.step) < int(msg.width):
            raise MessageError(
                "bad_image_size",
                f"image data has {len(msg.data)} bytes, expected height*step = "
                f"{msg.height}*{msg.step} = {expected} ({msg.width}x{msg.height} {msg.encoding})",
            )
    try:
        if hasattr(msg, "format"):
            # CompressedImage: decoded as stored (grey or BGR), converted below; asking
            # rosbags-image for mono8 fails on grey JPEGs
            img = message_to_cvimage(msg)
        else:
            try:
                img = message_to_cvimage(msg, "mono8")
            except ImageConversionError:
                # generic encodings (8UC3, 8UC4) have no colour space: decode as stored
                img = message_to_cvimage(msg)
    except ImageError as err:
        raise MessageError("bad_image", f"cannot decode image: {err}") from err
    except (ValueError, AssertionError, cv2.error) as err:
        # rosbags-image asserts when cv2.imdecode returns None (corrupt JPEG/PNG)
        raise MessageError("bad_image", f"cannot decode image: {err or 'corrupt data'}") from err
    if img is None or img.size == 0:
        raise MessageError("bad_image", "image did not decode")
    img = np.asarray(img)
    if img.ndim == 3:
        img = img[:, :, 0] if img.shape[2] == 1 else cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = _to_uint8(img)
    return np.ascontiguousarray(img)


def _to_uint8(img: NDArray[Any]) -> NDArray[np.uint8]:
    """Scale a 16-bit or float image to 8 bits (finite range stretched to 0..255)."""
    if img.dtype == np.uint16:
        return (img >> 8).astype(np.uint8)
    data = img.astype(np.float64)
    finite = np.isfinite(data)
    if not finite.any():
        raise MessageError("bad_image", "image has no finite pixel")
    lo, hi = float(data[finite].min()), float(data[finite].max())
    scale = 255.0 / (hi - lo) if hi > lo else 0.0
    out = np.where(finite, (data - lo) * scale, 0.0)
    return np.clip(out, 0, 255).astype(np.uint8)


def _field(msg: Any, *names: str) -> Any:
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    raise MessageError("bad_camera_info", f"message has none of the fields {names!r}")


def camera_model_from_info(msg: Any) -> CameraModel:
    """Build a :class:`CameraModel` from ``sensor_msgs/CameraInfo`` (ROS 1 or ROS 2 spelling).

    Raises:
        MessageError: zero/NaN focal length, unknown distortion model, bad sizes.
    """
    k = np.asarray(_field(msg, "k", "K"), dtype=np.float64)
    d = np.asarray(_field(msg, "d", "D"), dtype=np.float64)
    if k.size != 9:
        raise MessageError("bad_camera_info", f"CameraInfo k has {k.size} values, expected 9")
    try:
        return CameraModel(
            width=int(msg.width),
            height=int(msg.height),
            K=k.reshape(3, 3),
            D=d,
            distortion_model=str(msg.distortion_model),
            frame_id=str(msg.header.frame_id),
        )
    except RatkfError as err:
        raise MessageError("bad_camera_info", str(err)) from err


def _pose_fields(msg: Any) -> tuple[Any, NDArray[np.float64] | None, str]:
    msgtype = msg.__msgtype__
    if msgtype == "nav_msgs/msg/Odometry":
        cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        return msg.pose.pose, cov, str(msg.child_frame_id)
    if msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
        cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        return msg.pose.pose, cov, ""
    if msgtype == "geometry_msgs/msg/PoseStamped":
        return msg.pose, None, ""
    raise MessageError("bad_pose", f"unsupported pose type {msgtype!r}")


def pose_from_message(msg: Any) -> PoseSample:
    """Build a :class:`PoseSample` from Odometry, PoseStamped or PoseWithCovarianceStamped.

    A covariance that is all zeros (common for drivers that do not fill it) is reported
    as ``None``.

    Raises:
        MessageError: non-finite values, a zero quaternion, a non-PSD covariance.
    """
    pose, cov, child = _pose_fields(msg)
    p = pose.position
    o = pose.orientation
    position = np.array([p.x, p.y, p.z], dtype=np.float64)
    quat = np.array([o.x, o.y, o.z, o.w], dtype=np.float64)
    if not (np.isfinite(position).all() and np.isfinite(quat).all()):
        raise MessageError("bad_pose", f"non-finite pose {position.tolist()!r} {quat.tolist()!r}")
    norm = float(np.linalg.norm(quat))
    if not 0.9 < norm < 1.1:
        raise MessageError("bad_pose", f"quaternion {quat.tolist()!r} is not unit (|q|={norm:.3g})")
    quat /= norm
    if cov is not None:
        if not np.isfinite(cov).all():
            raise MessageError("bad_pose", "non-finite pose covariance")
        if not cov.any():
            cov = None
        else:
            cov = 0.5 * (cov + cov.T)
            if np.linalg.eigvalsh(cov).min() < -1e-9 * max(1.0, float(np.abs(cov).max())):
                raise MessageError("bad_pose", "pose covariance is not positive semi-definite")
    return PoseSample(
        stamp_ns=stamp_ns(msg),
        frame_id=str(msg.header.frame_id),
        child_frame_id=child,
        position=position,
        quat_xyzw=quat,
        covariance=cov,
    )


def transforms_from_tf(msg: Any) -> list[StaticTransform]:
    """Links of a ``tf2_msgs/TFMessage`` (bad links raise :class:`MessageError`)."""
    out = []
    for tf in msg.transforms:
        tr = tf.transform.translation
        rot = tf.transform.rotation
        translation = np.array([tr.x, tr.y, tr.z], dtype=np.float64)
        quat = np.array([rot.x, rot.y, rot.z, rot.w], dtype=np.float64)
        norm = float(np.linalg.norm(quat))
        if not (np.isfinite(translation).all() and np.isfinite(quat).all() and norm > 0.5):
            raise MessageError(
                "bad_tf", f"invalid transform {tf.header.frame_id!r} -> {tf.child_frame_id!r}"
            )
        out.append(
            StaticTransform(
                parent=str(tf.header.frame_id).lstrip("/"),
                child=str(tf.child_frame_id).lstrip("/"),
                translation=translation,
                quat_xyzw=quat / norm,
            )
        )
    return out
