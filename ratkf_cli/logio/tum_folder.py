"""A TUM RGB-D benchmark folder read as a log (a :class:`LogBackend`).

The TUM layout (Sturm et al., IROS 2012): ``rgb.txt`` lists ``timestamp filename`` of the
colour images under ``rgb/``; ``groundtruth.txt`` holds ``timestamp tx ty tz qx qy qz qw``,
the colour camera's optical frame in the motion-capture world frame; ``depth.txt`` and
``depth/`` (16-bit PNG, 5000 units per metre, registered to the colour image) are optional.

The folder reads as ROS 2 messages, serialised to CDR when streamed (never all at once):

- ``/camera/rgb/image_color``: ``sensor_msgs/msg/CompressedImage``, the PNG bytes as stored;
- ``/camera/rgb/camera_info``: ``sensor_msgs/msg/CameraInfo`` with each image, from TUM's
  published calibration when the folder name says freiburg1/2/3 (``fr3`` too; a warning
  says so), else absent (``--intrinsics`` then gives the camera);
- ``/groundtruth``: ``geometry_msgs/msg/PoseStamped`` in frame ``world``: a pose source
  without covariance (the run's default pose noise of such sources applies);
- ``/camera/depth/image``: ``sensor_msgs/msg/Image`` ``16UC1`` millimetres (REP 118), when
  ``depth.txt`` is present: a truth source for ``ratkf eval``.

Log time is the TUM timestamp of each line.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.typesys import get_typestore

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.backend import ROS2_TYPESTORE
from ratkf_cli.logio.records import (
    AttachmentInfo,
    AttachmentRecord,
    ChannelInfo,
    Loss,
    MetadataRecord,
    RawMessage,
)

__all__ = [
    "CAMERA_FRAME",
    "TUM_CALIBRATIONS",
    "TUM_TOPICS",
    "TumCalibration",
    "TumFolderBackend",
    "is_tum_folder",
    "tum_calibration_for",
]

#: The optical frame of the colour camera (images, CameraInfo and depth).
CAMERA_FRAME = "camera_rgb_optical_frame"
#: Frame of the ground-truth poses (the motion-capture world).
WORLD_FRAME = "world"
#: Depth PNG units per metre (TUM: 5000).
DEPTH_UNITS_PER_M = 5000.0

_IMAGE, _INFO, _POSE, _DEPTH = "image", "info", "pose", "depth"
#: Topic and ROS 2 type of each stream.
TUM_TOPICS = {
    _IMAGE: ("/camera/rgb/image_color", "sensor_msgs/msg/CompressedImage"),
    _INFO: ("/camera/rgb/camera_info", "sensor_msgs/msg/CameraInfo"),
    _POSE: ("/groundtruth", "geometry_msgs/msg/PoseStamped"),
    _DEPTH: ("/camera/depth/image", "sensor_msgs/msg/Image"),
}


@dataclass(frozen=True, slots=True)
class TumCalibration:
    """TUM's published colour camera calibration of one Kinect (640x480, pixels).

    Attributes:
        name: ``freiburg1``, ``freiburg2`` or ``freiburg3``.
        fx, fy, cx, cy: pinhole intrinsics, px.
        distortion: plumb_bob ``(k1, k2, p1, p2, k3)``.
    """

    name: str
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float]


#: https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats (freiburg3 images are
#: already undistorted: no distortion).
_D1 = (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
_D2 = (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)
TUM_CALIBRATIONS = {
    1: TumCalibration("freiburg1", 517.3, 516.5, 318.6, 255.3, _D1),
    2: TumCalibration("freiburg2", 520.9, 521.0, 325.1, 249.7, _D2),
    3: TumCalibration("freiburg3", 535.4, 539.2, 320.1, 247.6, (0.0, 0.0, 0.0, 0.0, 0.0)),
}

_CAMERA_NAME = re.compile(r"(?<![a-z0-9])(?:freiburg|fr)([123])(?![0-9])")


def is_tum_folder(path: Path) -> bool:
    """A directory holding a TUM ``rgb.txt`` (and no rosbag2 ``metadata.yaml``)."""
    return path.is_dir() and (path / "rgb.txt").is_file() and not (path / "metadata.yaml").exists()


def tum_calibration_for(path: Path) -> TumCalibration | None:
    """The calibration the folder name names (``freiburg3``, ``fr3``, case-insensitive;
    the folder's own name first, then its parents), or ``None``."""
    for part in (path.resolve().name, *(p.name for p in path.resolve().parents)):
        found = _CAMERA_NAME.findall(part.lower())
        if found:
            return TUM_CALIBRATIONS[int(found[0])]
    return None


def _stamp_ns(text: str, where: str) -> int:
    try:
        value = Decimal(text)
    except InvalidOperation as err:
        raise LogReadError(f"{where}: timestamp {text!r} is not a number") from err
    if not value.is_finite() or value < 0:
        raise LogReadError(f"{where}: timestamp {text!r} is not a time in seconds")
    return int(value * 1_000_000_000)


def _lines(path: Path) -> Iterator[tuple[str, list[str]]]:
    """``(where, fields)`` of every non-comment, non-empty line of a TUM list file."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise LogReadError(f"{path}: cannot read: {err}") from err
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if fields and not fields[0].startswith("#"):
            yield f"{path}:{number}", fields


def _file_list(folder: Path, name: str) -> tuple[list[int], list[Path]]:
    """Stamps (ns, ascending) and files of ``rgb.txt`` / ``depth.txt``.

    Raises:
        LogReadError: a line is not ``timestamp filename``, a file is missing, or the
            stamps do not increase.
    """
    stamps: list[int] = []
    files: list[Path] = []
    for where, fields in _lines(folder / name):
        if len(fields) != 2:
            raise LogReadError(f"{where}: expected 'timestamp filename', got {len(fields)} fields")
        stamp = _stamp_ns(fields[0], where)
        file = folder / fields[1]
        if not file.is_file():
            raise LogReadError(f"{where}: {fields[1]} is not a file in {folder}")
        if stamps and stamp <= stamps[-1]:
            raise LogReadError(f"{where}: timestamp {fields[0]} is not after the line before")
        stamps.append(stamp)
        files.append(file)
    return stamps, files


def _ground_truth(path: Path) -> tuple[list[int], np.ndarray]:
    """Stamps (ns) and ``(N, 7)`` ``tx ty tz qx qy qz qw`` rows of ``groundtruth.txt``.

    Raises:
        LogReadError: a line is not 8 numbers, a quaternion is zero, stamps do not increase.
    """
    stamps: list[int] = []
    rows: list[list[float]] = []
    for where, fields in _lines(path):
        if len(fields) != 8:
            raise LogReadError(
                f"{where}: expected 'timestamp tx ty tz qx qy qz qw', got {len(fields)} fields"
            )
        stamp = _stamp_ns(fields[0], where)
        try:
            values = [float(f) for f in fields[1:]]
        except ValueError as err:
            raise LogReadError(f"{where}: {err}") from err
        q = np.asarray(values[3:])
        if not np.isfinite(values).all() or np.linalg.norm(q) < 1e-9:
            raise LogReadError(f"{where}: not a pose (non-finite value or zero quaternion)")
        if stamps and stamp <= stamps[-1]:
            raise LogReadError(f"{where}: timestamp {fields[0]} is not after the line before")
        stamps.append(stamp)
        rows.append(values)
    return stamps, np.asarray(rows, dtype=np.float64).reshape(-1, 7)


def _png_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` from a PNG header (the image is not decoded)."""
    with path.open("rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n":
        raise LogReadError(f"{path}: not a PNG file")
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


class TumFolderBackend:
    """A TUM RGB-D folder as a log (see the module docstring and :class:`LogBackend`).

    Args:
        path: the folder holding ``rgb.txt``.

    Raises:
        LogReadError: a list file is malformed or names a missing file, or there is no
            ``groundtruth.txt``.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._store = get_typestore(ROS2_TYPESTORE)
        self._warnings: list[str] = []
        self._rgb_ns, self._rgb_files = _file_list(path, "rgb.txt")
        if not self._rgb_ns:
            raise LogReadError(f"{path / 'rgb.txt'}: lists no image")
        if not (path / "groundtruth.txt").is_file():
            raise LogReadError(f"{path}: TUM folder without groundtruth.txt (no pose source)")
        self._pose_ns, self._poses = _ground_truth(path / "groundtruth.txt")
        self._depth_ns: list[int] = []
        self._depth_files: list[Path] = []
        if (path / "depth.txt").is_file():
            self._depth_ns, self._depth_files = _file_list(path, "depth.txt")
        self._size = _png_size(self._rgb_files[0])
        self.calibration = tum_calibration_for(path)
        streams = {_IMAGE: self._rgb_ns, _POSE: self._pose_ns, _DEPTH: self._depth_ns}
        if self.calibration is not None:
            streams[_INFO] = self._rgb_ns
            c = self.calibration
            self._warnings.append(
                f"{path}: camera from TUM's published {c.name} calibration (the folder name "
                f"says {c.name}): fx {c.fx} fy {c.fy} cx {c.cx} cy {c.cy}, plumb_bob "
                f"{' '.join(str(d) for d in c.distortion)} on {TUM_TOPICS[_INFO][0]}; "
                "--intrinsics replaces it"
            )
        else:
            self._warnings.append(
                f"{path}: the folder name says no freiburg1/2/3 camera: no CameraInfo "
                "(pass --intrinsics)"
            )
        self._streams = {k: v for k, v in streams.items() if v}
        # every message in log-time order: (stamp, stream order, kind, index)
        order = {_INFO: 0, _IMAGE: 1, _DEPTH: 2, _POSE: 3}
        events = [
            (stamp, order[kind], kind, i)
            for kind, stamps in self._streams.items()
            for i, stamp in enumerate(stamps)
        ]
        events.sort()
        self._events = events
        self._channel_ids = {kind: n + 1 for n, kind in enumerate(sorted(self._streams))}

    # -- metadata -------------------------------------------------------------------------
    @property
    def container(self) -> str:
        """``tum`` (a TUM RGB-D folder)."""
        return "tum"

    @property
    def profile(self) -> str:
        """``ros2``: the messages are ROS 2 CDR."""
        return "ros2"

    @property
    def warnings(self) -> tuple[str, ...]:
        """Where the camera model comes from (one line)."""
        return tuple(self._warnings)

    @property
    def start_ns(self) -> int:
        """Stamp of the first line of any list, ns."""
        return self._events[0][0]

    @property
    def end_ns(self) -> int:
        """Stamp of the last line of any list, ns."""
        return self._events[-1][0]

    @property
    def message_count(self) -> int:
        """Images, CameraInfos, poses and depth images."""
        return len(self._events)

    @property
    def losses(self) -> tuple[Loss, ...]:
        """None: the folder is read whole or not at all."""
        return ()

    def channels(self) -> list[ChannelInfo]:
        """One channel per stream, with its ROS 2 ``.msg`` schema."""
        out = []
        for kind, stamps in self._streams.items():
            topic, msgtype = TUM_TOPICS[kind]
            out.append(
                ChannelInfo(
                    channel_id=self._channel_ids[kind],
                    topic=topic,
                    msgtype=msgtype,
                    schema_name=msgtype,
                    schema_encoding="ros2msg",
                    schema_data=self.schema_text(msgtype).encode(),
                    message_encoding="cdr",
                    metadata={},
                    count=len(stamps),
                )
            )
        return sorted(out, key=lambda c: c.channel_id)

    def metadata_records(self) -> list[MetadataRecord]:
        """None (a folder has no MCAP records)."""
        return []

    def attachments(self) -> Iterator[AttachmentRecord]:
        """None."""
        return iter(())

    def attachment_infos(self) -> Iterator[AttachmentInfo]:
        """None."""
        return iter(())

    # -- messages -------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """The folder's messages in log-time order, serialised one at a time.

        Raises:
            LogReadError: an image or depth file cannot be read.
        """
        wanted = set(topics) if topics is not None else None
        for stamp, _, kind, i in self._events:
            topic, msgtype = TUM_TOPICS[kind]
            if wanted is not None and topic not in wanted:
                continue
            yield RawMessage(
                topic=topic,
                msgtype=msgtype,
                log_time_ns=stamp,
                data=bytes(self._store.serialize_cdr(self._message(kind, i, stamp), msgtype)),
                serialization="cdr",
                channel_id=self._channel_ids[kind],
            )

    def _header(self, stamp: int, frame: str) -> Any:
        t = self._store.types
        time = t["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
        return t["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    def _message(self, kind: str, i: int, stamp: int) -> Any:
        t = self._store.types
        if kind == _POSE:
            x, y, z, qx, qy, qz, qw = (float(v) for v in self._poses[i])
            pose = t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=x, y=y, z=z),
                orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            )
            return t["geometry_msgs/msg/PoseStamped"](
                header=self._header(stamp, WORLD_FRAME), pose=pose
            )
        if kind == _IMAGE:
            data = np.frombuffer(self._read(self._rgb_files[i]), dtype=np.uint8)
            return t["sensor_msgs/msg/CompressedImage"](
                header=self._header(stamp, CAMERA_FRAME), format="png", data=data
            )
        if kind == _INFO:
            return self._camera_info(stamp)
        return self._depth_image(i, stamp)

    def _read(self, file: Path) -> bytes:
        try:
            return file.read_bytes()
        except OSError as err:
            raise LogReadError(f"{file}: cannot read: {err.strerror}") from err

    def _camera_info(self, stamp: int) -> Any:
        t = self._store.types
        c = self.calibration
        assert c is not None  # the stream exists only with a calibration
        w, h = self._size
        k = np.array([c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1], dtype=np.float64)
        p = np.array([c.fx, 0, c.cx, 0, 0, c.fy, c.cy, 0, 0, 0, 1, 0], dtype=np.float64)
        roi = t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        return t["sensor_msgs/msg/CameraInfo"](
            header=self._header(stamp, CAMERA_FRAME),
            height=h,
            width=w,
            distortion_model="plumb_bob",
            d=np.asarray(c.distortion, dtype=np.float64),
            k=k,
            r=np.eye(3).ravel(),
            p=p,
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    def _depth_image(self, i: int, stamp: int) -> Any:
        """A depth PNG as ``16UC1`` millimetres (TUM stores 1/5000 m)."""
        file = self._depth_files[i]
        raw = cv2.imdecode(np.frombuffer(self._read(file), np.uint8), cv2.IMREAD_ANYDEPTH)
        if raw is None or raw.ndim != 2:
            raise LogReadError(f"{file}: not a one-channel depth PNG")
        mm = np.rint(raw.astype(np.float64) * (1000.0 / DEPTH_UNITS_PER_M)).astype("<u2")
        h, w = mm.shape
        return self._store.types["sensor_msgs/msg/Image"](
            header=self._header(stamp, CAMERA_FRAME),
            height=h,
            width=w,
            encoding="16UC1",
            is_bigendian=0,
            step=2 * w,
            data=np.frombuffer(mm.tobytes(), dtype=np.uint8),
        )

    def decode(self, msg: RawMessage) -> Any:
        """The rosbags message object of a raw message.

        Raises:
            LogReadError: the bytes do not decode.
        """
        try:
            return self._store.deserialize_cdr(msg.data, msg.msgtype)
        except Exception as err:  # rosbags raises several types for bad bytes
            raise LogReadError(
                f"{self.path}: topic {msg.topic} at {msg.log_time_ns} ns: cannot decode "
                f"{msg.msgtype}: {err}"
            ) from err

    def to_cdr(self, msg: RawMessage) -> bytes:
        """The CDR bytes (as streamed)."""
        return msg.data

    def schema_text(self, msgtype: str) -> str:
        """The ROS 2 ``.msg`` text of ``msgtype`` with its dependencies."""
        return str(self._store.generate_msgdef(msgtype, ros_version=2)[0])

    def close(self) -> None:
        """Nothing to release (files are read one message at a time)."""
