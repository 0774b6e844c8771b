"""A bare MCAP sink with Foxglove protobuf schemas (``--format mcap-protobuf``).

The simulator's ROS 2 message objects are mapped to the Foxglove schemas that Foxglove's
panels read natively:

==============================  ==============================
ROS 2 type                      Foxglove schema
==============================  ==============================
sensor_msgs/msg/CompressedImage foxglove.CompressedImage
sensor_msgs/msg/Image           foxglove.RawImage
sensor_msgs/msg/CameraInfo      foxglove.CameraCalibration
nav_msgs/msg/Odometry           foxglove.PoseInFrame (pose only: no covariance, no twist)
tf2_msgs/msg/TFMessage          foxglove.FrameTransforms
==============================  ==============================

Schemas are ``protobuf`` FileDescriptorSets built by ``mcap-protobuf-support`` from the
``foxglove-schemas-protobuf`` classes; messages ``protobuf``; zstd chunks.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from ratkf_cli import __version__
from ratkf_cli.errors import LogWriteError

__all__ = ["FOXGLOVE_SCHEMAS", "ProtobufMcapSink", "to_foxglove"]

_NS = 1_000_000_000
_CHUNK_BYTES = 1 << 20

#: ROS 2 type → Foxglove schema name written for it.
FOXGLOVE_SCHEMAS = {
    "sensor_msgs/msg/CompressedImage": "foxglove.CompressedImage",
    "sensor_msgs/msg/Image": "foxglove.RawImage",
    "sensor_msgs/msg/CameraInfo": "foxglove.CameraCalibration",
    "nav_msgs/msg/Odometry": "foxglove.PoseInFrame",
    "tf2_msgs/msg/TFMessage": "foxglove.FrameTransforms",
}


def _classes() -> dict[str, Any]:
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    return {
        "foxglove.CompressedImage": CompressedImage,
        "foxglove.RawImage": RawImage,
        "foxglove.CameraCalibration": CameraCalibration,
        "foxglove.PoseInFrame": PoseInFrame,
        "foxglove.FrameTransforms": FrameTransforms,
    }


def _timestamp(stamp: Any) -> dict[str, int]:
    return {"seconds": int(stamp.sec), "nanos": int(stamp.nanosec)}


def _xyz(v: Any) -> dict[str, float]:
    return {"x": float(v.x), "y": float(v.y), "z": float(v.z)}


def _xyzw(q: Any) -> dict[str, float]:
    return {"x": float(q.x), "y": float(q.y), "z": float(q.z), "w": float(q.w)}


def _compressed(m: Any) -> dict[str, Any]:
    fmt = "png" if "png" in str(m.format).lower() else "jpeg"
    return {
        "timestamp": _timestamp(m.header.stamp),
        "frame_id": m.header.frame_id,
        "data": bytes(m.data),
        "format": fmt,
    }


def _raw(m: Any) -> dict[str, Any]:
    return {
        "timestamp": _timestamp(m.header.stamp),
        "frame_id": m.header.frame_id,
        "width": int(m.width),
        "height": int(m.height),
        "encoding": m.encoding,
        "step": int(m.step),
        "data": bytes(m.data),
    }


def _calibration(m: Any) -> dict[str, Any]:
    return {
        "timestamp": _timestamp(m.header.stamp),
        "frame_id": m.header.frame_id,
        "width": int(m.width),
        "height": int(m.height),
        "distortion_model": m.distortion_model,
        "D": [float(v) for v in m.d],
        "K": [float(v) for v in m.k],
        "R": [float(v) for v in m.r],
        "P": [float(v) for v in m.p],
    }


def _pose(m: Any) -> dict[str, Any]:
    pose = m.pose.pose
    return {
        "timestamp": _timestamp(m.header.stamp),
        "frame_id": m.header.frame_id,
        "pose": {"position": _xyz(pose.position), "orientation": _xyzw(pose.orientation)},
    }


def _transforms(m: Any) -> dict[str, Any]:
    return {
        "transforms": [
            {
                "timestamp": _timestamp(tf.header.stamp),
                "parent_frame_id": tf.header.frame_id,
                "child_frame_id": tf.child_frame_id,
                "translation": _xyz(tf.transform.translation),
                "rotation": _xyzw(tf.transform.rotation),
            }
            for tf in m.transforms
        ]
    }


_MAPPERS: dict[str, Callable[[Any], dict[str, Any]]] = {
    "sensor_msgs/msg/CompressedImage": _compressed,
    "sensor_msgs/msg/Image": _raw,
    "sensor_msgs/msg/CameraInfo": _calibration,
    "nav_msgs/msg/Odometry": _pose,
    "tf2_msgs/msg/TFMessage": _transforms,
}


def to_foxglove(message: Any, classes: dict[str, Any] | None = None) -> Any:
    """The Foxglove protobuf message for a ROS 2 typestore object (see the module table).

    Raises:
        LogWriteError: a type without a Foxglove counterpart.
    """
    msgtype = message.__msgtype__
    name = FOXGLOVE_SCHEMAS.get(msgtype)
    if name is None:
        raise LogWriteError(f"type {msgtype!r} has no Foxglove protobuf schema here")
    cls = (classes or _classes())[name]
    return cls(**_MAPPERS[msgtype](message))


class ProtobufMcapSink:
    """Bare MCAP with Foxglove protobuf schemas through ``mcap.writer.Writer``.

    Args:
        path: file to create.
        metadata: ``{name: {key: value}}`` MCAP metadata records.
    """

    def __init__(self, path: Path, metadata: dict[str, dict[str, str]] | None = None) -> None:
        from mcap_protobuf.schema import build_file_descriptor_set

        self._build = build_file_descriptor_set
        self._classes = _classes()
        self._stream: IO[bytes] = path.open("xb")
        self._writer = McapWriter(
            self._stream, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD
        )
        self._writer.start(profile="", library=f"ratkf {__version__} simulate")
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, data)
        self._schemas: dict[str, int] = {}
        self._channels: list[tuple[int, int]] = []  # (channel id, sequence)

    def add_topic(self, topic: str, msgtype: str, *, latched: bool = False) -> int:
        """See :meth:`LogSink.add_topic` (``latched`` has no protobuf equivalent)."""
        del latched
        name = FOXGLOVE_SCHEMAS.get(msgtype)
        if name is None:
            raise LogWriteError(f"{topic}: type {msgtype!r} has no Foxglove protobuf schema here")
        if name not in self._schemas:
            fds = self._build(self._classes[name])
            self._schemas[name] = self._writer.register_schema(
                name=name, encoding="protobuf", data=fds.SerializeToString()
            )
        cid = self._writer.register_channel(
            topic=topic, message_encoding="protobuf", schema_id=self._schemas[name]
        )
        self._channels.append((cid, 0))
        return len(self._channels) - 1

    def write(self, topic_id: int, log_time_ns: int, message: Any) -> None:
        """See :meth:`LogSink.write` (publish time = log time)."""
        cid, seq = self._channels[topic_id]
        data = to_foxglove(message, self._classes).SerializeToString()
        self._writer.add_message(
            channel_id=cid, log_time=log_time_ns, data=data, publish_time=log_time_ns, sequence=seq
        )
        self._channels[topic_id] = (cid, seq + 1)

    def close(self) -> None:
        """See :meth:`LogSink.close`."""
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._stream.close()

    def abort(self) -> None:
        """See :meth:`LogSink.abort`."""
        self._stream.close()
