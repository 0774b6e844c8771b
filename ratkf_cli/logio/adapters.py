"""Turn decoded messages into ratkf records.

Each adapter takes a decoded message and raises :class:`MessageError` for a single bad
message, which the pipeline counts and skips. Messages are ROS objects from rosbags (ROS 1
and ROS 2 decode to the same ROS 2 shaped objects; ROS 1 ``K/D/P`` spellings are handled),
Foxglove protobuf messages, or Foxglove JSON messages
(:class:`ratkf_cli.logio.mcap_backend.JsonMessage`).
"""

from __future__ import annotations

import base64
import binascii
import functools
import math
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from rosbags.image import ImageConversionError, ImageError, ImageFormatError, message_to_cvimage
from rosbags.image.image import to_cvtype

from ratkf_cli.errors import RatkfError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.logio.image_header import encoded_image_size
from ratkf_cli.logio.records import PoseSample, StaticTransform
from ratkf_cli.skips import SkipReason

__all__ = [
    "CAMERA_INFO_TYPES",
    "IMAGE_TYPES",
    "POSE_TYPES",
    "TF_TYPES",
    "MessageError",
    "camera_model_from_info",
    "frame_id",
    "gray_from_image",
    "message_type",
    "pose_from_message",
    "stamp_ns",
    "stamped_transforms_from_tf",
    "transforms_from_tf",
]

IMAGE_TYPES = (
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CompressedImage",
    "foxglove.RawImage",
    "foxglove.CompressedImage",
)
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo", "foxglove.CameraCalibration")
POSE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
    "foxglove.PoseInFrame",
    "foxglove.PosesInFrame",
)
TF_TYPES = (
    "tf2_msgs/msg/TFMessage",
    "tf/msg/tfMessage",  # ROS 1 tf (before tf2), same layout
    "foxglove.FrameTransforms",
    "foxglove.FrameTransform",
)

_NS = 1_000_000_000


class MessageError(RatkfError):
    """One message that cannot be used; ``reason`` says why (the skip counter to add to)."""

    def __init__(self, reason: SkipReason, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


def message_type(msg: Any) -> str:
    """Type name of a decoded message: ``sensor_msgs/msg/Image``, ``foxglove.RawImage``."""
    name = getattr(msg, "__msgtype__", None)
    if name:
        return str(name)
    descriptor = getattr(msg, "DESCRIPTOR", None)  # protobuf
    if descriptor is not None:
        return str(descriptor.full_name)
    return type(msg).__name__


def _is_foxglove(msg: Any) -> bool:
    return message_type(msg).startswith("foxglove.")


def _time_ns(t: Any) -> int:
    """ROS ``Time`` (sec, nanosec), protobuf ``Timestamp`` (seconds, nanos) or Foxglove
    JSON time (sec, nsec) in nanoseconds."""
    if hasattr(t, "nanosec"):
        return int(t.sec) * _NS + int(t.nanosec)
    if hasattr(t, "nanos"):
        return int(t.seconds) * _NS + int(t.nanos)
    return int(getattr(t, "sec", 0)) * _NS + int(getattr(t, "nsec", 0))


def stamp_ns(msg: Any) -> int:
    """Header stamp (Foxglove: ``timestamp``) of a message in nanoseconds."""
    if _is_foxglove(msg):
        return _time_ns(msg.timestamp)
    return _time_ns(msg.header.stamp)


def frame_id(msg: Any) -> str:
    """``header.frame_id`` (Foxglove: ``frame_id``) of a message."""
    if _is_foxglove(msg):
        return str(getattr(msg, "frame_id", ""))
    return str(msg.header.frame_id)


def _bytes(data: Any) -> bytes:
    """Message bytes: ROS arrays and protobuf bytes as they are, JSON base64 text decoded."""
    if isinstance(data, str):
        try:
            return base64.b64decode(data, validate=True)
        except (binascii.Error, ValueError) as err:
            raise MessageError(SkipReason.BAD_IMAGE, f"image data is not base64: {err}") from err
    if isinstance(data, np.ndarray):
        return data.tobytes()
    return bytes(data)


def _check_size(width: int, height: int, expected: tuple[int, int] | None, what: str) -> None:
    """``image_size_mismatch`` unless ``width x height`` is ``expected`` (or it is None)."""
    if expected is not None and (width, height) != tuple(expected):
        raise MessageError(
            SkipReason.IMAGE_SIZE_MISMATCH,
            f"{what} {width}x{height} but CameraInfo {expected[0]}x{expected[1]} (not decoded)",
        )


def _ros_like_image(msg: Any, expected_size: tuple[int, int] | None = None) -> Any:
    """A ``sensor_msgs`` shaped image (what rosbags-image reads) with unpadded rows.

    Foxglove images are mapped field by field; an ``Image`` whose ``step`` is larger
    than ``width`` x bytes per pixel has its row padding removed. With ``expected_size``
    (width, height), an image that claims another size, in its fields or in its PNG or
    JPEG header, is rejected before anything is decoded or copied.

    Raises:
        MessageError: unknown encoding, data length other than ``height * step``, or a
            size other than ``expected_size``.
    """
    mtype = message_type(msg)
    if hasattr(msg, "format"):  # sensor_msgs/CompressedImage, foxglove.CompressedImage
        encoded = np.frombuffer(_bytes(msg.data), dtype=np.uint8)
        claimed = encoded_image_size(encoded) if expected_size is not None else None
        if claimed is not None:
            _check_size(*claimed, expected_size, f"{msg.format} header claims")
        return SimpleNamespace(format=str(msg.format), data=encoded)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    _check_size(width, height, expected_size, "image")
    encoding = str(msg.encoding)
    data = _bytes(msg.data)
    expected = height * step
    try:
        _, _, typestr, nchan = to_cvtype(encoding)
    except ImageError as err:
        raise MessageError(
            SkipReason.BAD_IMAGE_ENCODING, f"cannot decode {mtype} image: {err}"
        ) from err
    row = width * np.dtype(typestr).itemsize * nchan
    if len(data) != expected or step < row:
        raise MessageError(
            SkipReason.BAD_IMAGE_SIZE,
            f"image data has {len(data)} bytes, expected height*step = "
            f"{height}*{step} = {expected} ({width}x{height} {encoding})",
        )
    if step > row:
        data = np.frombuffer(data, dtype=np.uint8).reshape(height, step)[:, :row].tobytes()
    return SimpleNamespace(
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=int(getattr(msg, "is_bigendian", 0)),
        step=row,
        data=np.frombuffer(data, dtype=np.uint8),
    )


def gray_from_image(msg: Any, expected_size: tuple[int, int] | None = None) -> NDArray[np.uint8]:
    """Decode an image message to an 8-bit grey ``(H, W)`` array.

    Accepts ``sensor_msgs/Image`` (every rosbags-image encoding: mono8/16, 8UC1/3,
    16UC1, 32FC1, rgb8, bgr8, rgba8, bgra8, bayer_*, yuv422/uyvy, yuyv; ``step`` row
    padding and ``is_bigendian`` honoured), ``CompressedImage`` (JPEG, PNG) and Foxglove
    ``RawImage`` / ``CompressedImage``. Colour is converted to grey; 16-bit and float
    images are scaled to 8 bits.

    Args:
        msg: the image message.
        expected_size: ``(width, height)`` of the CameraInfo: an image of another size
            (by its fields, or its PNG/JPEG header) is rejected without being decoded.

    Raises:
        MessageError: unknown encoding, wrong data length, undecodable JPEG/PNG, a
            JPEG cut short (no end-of-image marker), or ``image_size_mismatch``.
    """
    msg = _ros_like_image(msg, expected_size)
    compressed = hasattr(msg, "format")
    if compressed:
        _check_jpeg_end(msg.data)
    try:
        if compressed:
            # CompressedImage: decoded as stored (grey or BGR), converted below; asking
            # rosbags-image for mono8 fails on grey JPEGs
            img = message_to_cvimage(msg)
        else:
            try:
                img = message_to_cvimage(msg, "mono8")
            except ImageConversionError:
                # generic encodings (8UC3, 8UC4) have no colour space: decode as stored
                img = message_to_cvimage(msg)
    except ImageFormatError as err:
        raise MessageError(SkipReason.BAD_IMAGE_ENCODING, f"cannot decode image: {err}") from err
    except ImageError as err:
        raise MessageError(SkipReason.BAD_IMAGE, f"cannot decode image: {err}") from err
    except (ValueError, AssertionError, cv2.error) as err:
        # rosbags-image asserts when cv2.imdecode returns None (corrupt JPEG/PNG)
        raise MessageError(
            SkipReason.BAD_IMAGE, f"cannot decode image: {err or 'corrupt data'}"
        ) from err
    if img is None or img.size == 0:
        raise MessageError(SkipReason.BAD_IMAGE, "image did not decode")
    img = np.asarray(img)
    if img.ndim == 3:
        img = img[:, :, 0] if img.shape[2] == 1 else cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = _to_uint8(img)
    return np.ascontiguousarray(img)


def _check_jpeg_end(data: Any) -> None:
    """A JPEG (by its start-of-image marker) must end with its end-of-image marker, zero
    padding aside. OpenCV gives no image for one cut short either, but only after
    libjpeg has printed "Corrupt JPEG data: premature end of data segment" on stderr, a
    line per image that no caller can catch: checked first, it is a counted skip only.

    Raises:
        MessageError: ``bad_image``, the data is a JPEG cut short.
    """
    if bytes(data[:2]) != b"\xff\xd8":
        return
    if not bytes(data[-64:]).rstrip(b"\x00").endswith(b"\xff\xd9"):
        raise MessageError(
            SkipReason.BAD_IMAGE,
            f"JPEG of {len(data)} bytes ends without its end-of-image marker (cut short)",
        )


def _to_uint8(img: NDArray[Any]) -> NDArray[np.uint8]:
    """Scale a 16-bit or float image to 8 bits (finite range stretched to 0..255)."""
    if img.dtype == np.uint16:
        high: NDArray[np.uint16] = img >> 8
        return high.astype(np.uint8)
    data = img.astype(np.float64)
    finite = np.isfinite(data)
    if not finite.any():
        raise MessageError(SkipReason.BAD_IMAGE, "image has no finite pixel")
    lo, hi = float(data[finite].min()), float(data[finite].max())
    scale = 255.0 / (hi - lo) if hi > lo else 0.0
    out = np.where(finite, (data - lo) * scale, 0.0)
    return np.clip(out, 0, 255).astype(np.uint8)


def _field(msg: Any, *names: str) -> Any:
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    raise MessageError(SkipReason.BAD_CAMERA_INFO, f"message has none of the fields {names!r}")


def camera_model_from_info(msg: Any) -> CameraModel:
    """Build a :class:`CameraModel` from ``sensor_msgs/CameraInfo`` (ROS 1 ``K/D`` or
    ROS 2 ``k/d`` spelling) or ``foxglove.CameraCalibration``.

    Raises:
        MessageError: zero/NaN focal length, unknown distortion model, bad sizes.
    """
    k = np.asarray(list(_field(msg, "k", "K")), dtype=np.float64)
    d = np.asarray(list(_field(msg, "d", "D")), dtype=np.float64)
    if k.size != 9:
        raise MessageError(
            SkipReason.BAD_CAMERA_INFO, f"CameraInfo k has {k.size} values, expected 9"
        )
    try:
        return CameraModel(
            width=int(msg.width),
            height=int(msg.height),
            K=k.reshape(3, 3),
            D=d,
            distortion_model=str(msg.distortion_model),
            frame_id=frame_id(msg),
        )
    except RatkfError as err:
        raise MessageError(SkipReason.BAD_CAMERA_INFO, str(err)) from err


def _xyz(v: Any) -> NDArray[np.float64]:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def _xyzw(q: Any) -> NDArray[np.float64]:
    return np.array([q.x, q.y, q.z, q.w], dtype=np.float64)


def _pose_fields(
    msg: Any,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None, str]:
    """``(position, quat_xyzw, covariance or None, child frame)`` of a pose message."""
    msgtype = message_type(msg)
    if msgtype == "nav_msgs/msg/Odometry":
        cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        pose = msg.pose.pose
        return _xyz(pose.position), _xyzw(pose.orientation), cov, str(msg.child_frame_id)
    if msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
        cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        pose = msg.pose.pose
        return _xyz(pose.position), _xyzw(pose.orientation), cov, ""
    if msgtype in ("geometry_msgs/msg/PoseStamped", "foxglove.PoseInFrame"):
        return _xyz(msg.pose.position), _xyzw(msg.pose.orientation), None, ""
    if msgtype == "geometry_msgs/msg/TransformStamped":
        tf = msg.transform
        return _xyz(tf.translation), _xyzw(tf.rotation), None, str(msg.child_frame_id)
    if msgtype == "foxglove.PosesInFrame":
        if len(msg.poses) == 0:
            raise MessageError(SkipReason.BAD_POSE, "PosesInFrame holds no pose")
        pose = msg.poses[0]
        return _xyz(pose.position), _xyzw(pose.orientation), None, ""
    raise MessageError(SkipReason.BAD_POSE, f"unsupported pose type {msgtype!r}")


@functools.lru_cache(maxsize=16)
def _checked_covariance(cov_bytes: bytes) -> tuple[str | None, bytes | None]:
    """``(problem, symmetrised covariance bytes)`` of a ``(6, 6)`` float64 covariance
    (as bytes): the problem (``None``: none) of a non-finite or non-PSD one, and
    ``None`` bytes for an all-zero one.

    Cached: most pose sources repeat one covariance for every message.
    """
    cov = np.frombuffer(cov_bytes, dtype=np.float64).reshape(6, 6)
    if not np.isfinite(cov).all():
        return "non-finite pose covariance", None
    if not cov.any():
        return None, None
    sym = 0.5 * (cov + cov.T)
    if not bool(np.linalg.eigvalsh(sym).min() >= -1e-9 * max(1.0, float(np.abs(sym).max()))):
        return "pose covariance is not positive semi-definite", None
    return None, sym.tobytes()


def pose_from_message(msg: Any) -> PoseSample:
    """Build a :class:`PoseSample` from a pose message.

    Sources: ``Odometry`` (pose covariance, child frame), ``PoseWithCovarianceStamped``
    (covariance), ``PoseStamped``, ``TransformStamped`` (child frame), Foxglove
    ``PoseInFrame`` and ``PosesInFrame`` (its first pose). A covariance that is all zeros
    (common for drivers that do not fill it) is reported as ``None``.

    Raises:
        MessageError: non-finite values, a zero quaternion, a non-PSD covariance.
    """
    position, quat, cov, child = _pose_fields(msg)
    return pose_sample(stamp_ns(msg), frame_id(msg), child, position, quat, cov)


def pose_sample(
    stamp: int,
    frame: str,
    child: str,
    position: NDArray[np.float64],
    quat: NDArray[np.float64],
    cov: NDArray[np.float64] | None,
) -> PoseSample:
    """The checked :class:`PoseSample` of a pose message's fields (see
    :func:`pose_from_message`): ``position`` ``(3,)`` m, ``quat`` ``(4,)`` x y z w
    (normalised here, in place), ``cov`` ``(6, 6)`` or ``None``.

    Raises:
        MessageError: non-finite values, a zero quaternion, a non-PSD covariance.
    """
    values = (*position.tolist(), *quat.tolist())  # Python floats: cheaper than numpy here
    if not all(map(math.isfinite, values)):
        raise MessageError(
            SkipReason.POSE_NONFINITE, f"non-finite pose {position.tolist()!r} {quat.tolist()!r}"
        )
    norm = math.sqrt(sum(q * q for q in values[3:]))
    if not 0.9 < norm < 1.1:
        raise MessageError(
            SkipReason.POSE_BAD_QUATERNION,
            f"quaternion {quat.tolist()!r} is not unit (|q|={norm:.3g})",
        )
    quat /= norm
    if cov is not None:
        problem, sym = _checked_covariance(np.asarray(cov, dtype=np.float64).tobytes())
        if problem is not None:
            raise MessageError(SkipReason.POSE_BAD_COVARIANCE, problem)
        cov = None if sym is None else np.frombuffer(sym, dtype=np.float64).reshape(6, 6).copy()
    return PoseSample(
        stamp_ns=stamp,
        frame_id=frame,
        child_frame_id=child,
        position=position,
        quat_xyzw=quat,
        covariance=cov,
    )


def _tf_links(msg: Any) -> list[tuple[int, str, str, Any, Any]]:
    """``(stamp_ns, parent, child, translation, rotation)`` of each link of a tf message."""
    msgtype = message_type(msg)
    if msgtype in ("foxglove.FrameTransform", "foxglove.FrameTransforms"):
        items = [msg] if msgtype == "foxglove.FrameTransform" else list(msg.transforms)
        return [
            (
                _time_ns(tf.timestamp),
                str(tf.parent_frame_id),
                str(tf.child_frame_id),
                tf.translation,
                tf.rotation,
            )
            for tf in items
        ]
    return [
        (
            _time_ns(tf.header.stamp),
            str(tf.header.frame_id),
            str(tf.child_frame_id),
            tf.transform.translation,
            tf.transform.rotation,
        )
        for tf in msg.transforms
    ]


def stamped_transforms_from_tf(msg: Any) -> list[tuple[int, StaticTransform]]:
    """``(stamp_ns, link)`` for each link of a ``tf2_msgs/TFMessage`` or Foxglove
    ``FrameTransform(s)`` (a bad link raises :class:`MessageError`)."""
    out = []
    for stamp, parent, child, tr, rot in _tf_links(msg):
        translation = _xyz(tr)
        quat = _xyzw(rot)
        norm = float(np.linalg.norm(quat))
        if not (np.isfinite(translation).all() and np.isfinite(quat).all() and norm > 0.5):
            raise MessageError(SkipReason.BAD_TF, f"invalid transform {parent!r} -> {child!r}")
        out.append(
            (
                stamp,
                StaticTransform(
                    parent=parent.lstrip("/"),
                    child=child.lstrip("/"),
                    translation=translation,
                    quat_xyzw=quat / norm,
                ),
            )
        )
    return out


def transforms_from_tf(msg: Any) -> list[StaticTransform]:
    """Links of a ``tf2_msgs/TFMessage`` or Foxglove ``FrameTransform(s)`` (a bad link
    raises :class:`MessageError`)."""
    return [link for _, link in stamped_transforms_from_tf(msg)]
