"""The output log: a ROS 2 MCAP (``ros2msg`` schemas, CDR messages, zstd chunks).

Input metadata records and attachments are copied as stored
(:meth:`OutputWriter.copy_metadata`, :meth:`OutputWriter.copy_attachment`), except a
metadata record named :data:`METADATA_NAME`, the name of the run's own record.

The writer writes to ``OUT.partial`` and renames it to ``OUT`` in :meth:`OutputWriter.close`;
on any error (or :meth:`OutputWriter.abort`) the partial file is removed, so a failed
run never leaves a half-written ``OUT``. The topics and messages are the output contract
of ``DESIGN.md`` and are documented field by field in ``formats/README.md``.

Messages are serialised in the caller's thread; the mcap ``Writer`` itself (chunking, zstd,
file writes) runs on a :class:`~ratkf_cli.output.writer_thread.WriterThread`, in call
order, with at most 16 MiB of messages waiting. A write error there (e.g. a full disk) is
raised by the next call of this writer, and aborts it like any other write error.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import mcap
import numpy as np
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

from ratkf_cli import __version__, partials
from ratkf_cli.errors import LogWriteError
from ratkf_cli.estimation.records import FrameCounts, LandmarkTable, UpdateBatch
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.health.verdict import Health
from ratkf_cli.logio.records import StaticTransform
from ratkf_cli.output import cdr, tf_message
from ratkf_cli.output.cloud import cloud
from ratkf_cli.output.conventions import StampRangeError, split_stamp_ns, validate_method_name
from ratkf_cli.output.ellipsoid_cache import EllipsoidCache
from ratkf_cli.output.ellipsoids import converged_mask
from ratkf_cli.output.finite_rows import finite_landmark_mask
from ratkf_cli.output.typestore import output_typestore, schema_text
from ratkf_cli.output.writer_thread import WriterThread

__all__ = [
    "CAMERA_POSE_TOPIC",
    "DIAGNOSTICS_TOPIC",
    "METADATA_NAME",
    "OUTPUT_NAMESPACE",
    "TF_TOPIC",
    "TRACKS_TOPIC",
    "FrameOutput",
    "MethodFrame",
    "OutputWriter",
    "TrackOverlay",
    "is_output_topic",
    "method_topic",
]

#: Prefix of every topic the writer owns (copied input topics may not use it).
OUTPUT_NAMESPACE = "/ratkf/"
TRACKS_TOPIC = "/ratkf/tracks"
CAMERA_POSE_TOPIC = "/ratkf/camera_pose"
#: Shared with copied input topics of the same name (each keeps its own schema record).
TF_TOPIC = "/tf"
DIAGNOSTICS_TOPIC = "/diagnostics"
#: Name of the MCAP metadata record holding the run configuration.
METADATA_NAME = "ratkf"

_CHUNK_SIZE = 4 * 1024 * 1024  # bytes of uncompressed messages per zstd chunk

_LANDMARKS = "ratkf_msgs/msg/LandmarkArray"
_FRAME_DIAGNOSTICS = "ratkf_msgs/msg/FrameDiagnostics"
_CLOUD = "sensor_msgs/msg/PointCloud2"
_MARKERS = "visualization_msgs/msg/MarkerArray"
_ANNOTATIONS = "foxglove_msgs/msg/ImageAnnotations"
_POSE = "geometry_msgs/msg/PoseStamped"
_TF = "tf2_msgs/msg/TFMessage"
_DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"


def method_topic(method: str, leaf: str) -> str:
    """The topic ``/ratkf/<method>/<leaf>``.

    Args:
        method: estimation method name, e.g. ``"rational"``.
        leaf: ``"landmarks"``, ``"map"``, ``"retired"``, ``"diagnostics"``, ``"cloud"`` or
            ``"ellipsoids"``.

    Returns:
        The topic name.

    Raises:
        ValueError: ``method`` cannot name a topic (see
            :func:`ratkf_cli.output.conventions.validate_method_name`).
    """
    return f"{OUTPUT_NAMESPACE}{validate_method_name(method)}/{leaf}"


def is_output_topic(topic: str) -> bool:
    """Whether ``topic`` lies in the writer's own namespace ``/ratkf/``.

    Such an input topic (e.g. from replaying an earlier ratkf output) cannot be copied:
    it would mix with this run's results.

    Args:
        topic: a topic name.

    Returns:
        ``True`` for ``/ratkf`` and every topic below it.
    """
    return topic == OUTPUT_NAMESPACE.rstrip("/") or topic.startswith(OUTPUT_NAMESPACE)


@dataclass(frozen=True, slots=True, eq=False)
class TrackOverlay:
    """The tracker's features at one image, drawn on ``/ratkf/tracks``.

    Attributes:
        ids: ``(M,)`` uint64 track ids.
        raw_px: ``(M, 2)`` float32 current raw (distorted) pixels ``u, v``; OpenCV
            convention (centre of the top-left pixel = ``(0, 0)``).
        tails_px: ``(M, K, 2)`` float32 recent raw pixels of each track, oldest → newest,
            NaN-padded at the start; the drawn tail ends at ``raw_px`` (a last entry equal
            to it is not repeated).
        is_new: ``(M,)`` bool, the track was born at this image.
    """

    ids: NDArray[np.uint64]
    raw_px: NDArray[np.float32]
    tails_px: NDArray[np.float32]
    is_new: NDArray[np.bool_]


@dataclass(frozen=True, slots=True, eq=False)
class MethodFrame:
    """One method's results at one image.

    Attributes:
        method: method name (``ekf``, ``rational``, …): the ``<m>`` of the topics.
        updated: landmarks created or updated at this image → ``/ratkf/<m>/landmarks``.
        batch: this image's updates → ``FrameDiagnostics.updates``.
        counts: this image's counts → ``/ratkf/<m>/diagnostics`` and ``/diagnostics``.
        map: one ``/ratkf/<m>/map`` message (a map or one part of it; more parts of the
            same image: :meth:`OutputWriter.write_map`), or ``None``.
        retired: landmarks whose track ended at this image → ``/ratkf/<m>/retired``
            (not written when ``None`` or empty).
        cloud: landmarks → ``/ratkf/<m>/cloud`` (not written when ``None`` or empty).
        ellipsoids: candidate landmarks → ``/ratkf/<m>/ellipsoids``, of which the converged
            ones are drawn (:func:`~ratkf_cli.output.publication.converged_mask`, at the
            frame's camera); written (maybe with no ellipsoid) unless ``None``.
        (Which landmarks go where is :mod:`ratkf_cli.output.publication`'s policy.)
    """

    method: str
    updated: LandmarkTable
    batch: UpdateBatch
    counts: FrameCounts
    map: LandmarkTable | None
    retired: LandmarkTable | None = None
    cloud: LandmarkTable | None = None
    ellipsoids: LandmarkTable | None = None


@dataclass(frozen=True, slots=True, eq=False)
class FrameOutput:
    """Everything written for one image.

    Attributes:
        stamp_ns: image header stamp, ns: header stamp and ``log_time`` (and
            ``publish_time``) of every message written for the image.
        world_frame: frame of positions, e.g. ``"odom"``.
        camera_frame: camera optical frame id, e.g. ``"camera_optical_frame"``.
        image_topic: the input image topic (reported in ``/diagnostics``).
        pose: camera pose used for the image.
        tracks: the tracked features.
        methods: one entry per method, names unique.
        skipped: input messages skipped so far, per reason (the ``ratkf/input`` status of
            ``/diagnostics``).
        tf: the ``/tf`` links to publish at the image (chosen by
            :class:`~ratkf_cli.sync.tf_output.OutputTfPlanner`; empty: no ``/tf`` message),
            or ``None`` for ``world_frame → camera_frame`` at ``pose`` (a writer used on
            its own, with no input tf tree in the output).
        health: the health verdict per method, given with the last image of a run (its
            ``/diagnostics`` then carry the verdicts); empty before.
    """

    stamp_ns: int
    world_frame: str
    camera_frame: str
    image_topic: str
    pose: CameraPose
    tracks: TrackOverlay
    methods: Sequence[MethodFrame]
    skipped: Mapping[str, int] = field(default_factory=dict)
    tf: Sequence[StaticTransform] | None = None
    health: Mapping[str, Health] = field(default_factory=dict)


class OutputWriter:
    """Writer of the output MCAP; a context manager (an exception inside aborts).

    Example::

        with OutputWriter(Path("out.mcap"), metadata={"input": "in.bag"}) as out:
            out.copy_message("/camera/image_raw", msgtype, schema, cdr, log_time_ns)
            out.write_frame(frame)
        # out.mcap now exists; on an exception neither it nor out.mcap.partial does.
    """

    def __init__(self, path: Path, *, metadata: Mapping[str, str], force: bool = False) -> None:
        """Create ``f"{path}.partial"`` and write the MCAP header and metadata record.

        Args:
            path: final output file.
            metadata: run configuration (version, input path, options …) written as the MCAP
                metadata record named :data:`METADATA_NAME`; keys and values are strings.
            force: replace an existing ``path`` (at :meth:`close`).

        Raises:
            LogWriteError: ``path`` exists and ``force`` is false, ``path`` is a directory,
                its directory is missing, or the partial file cannot be created.
            TypeError: a metadata key or value is not a ``str``.
        """
        self._path = Path(path)
        self._partial = Path(f"{self._path}.partial")
        self._force = force
        self._file: IO[bytes] | None = None
        self._mcap: Writer | None = None
        self._thread: WriterThread | None = None
        self._closed = False
        self._typestore = output_typestore()
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[tuple[str, int], int] = {}
        self._sequence: dict[int, int] = {}
        self._own_schemas: dict[str, str] = {}
        self._method_topics: dict[str, dict[str, str]] = {}
        self._landmarks_total: dict[str, int] = {}
        self._dropped: dict[str, int] = {}
        self._ellipsoids: dict[str, EllipsoidCache] = {}  # per topic: the previous message

        record = dict(metadata)
        for key, value in record.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(f"metadata must map str to str, got {key!r}: {value!r}")

        if self._path.is_dir():
            raise LogWriteError(f"{self._path}: output is a directory")
        if os.path.lexists(self._path) and not force:
            raise LogWriteError(f"{self._path}: output exists (use --force to overwrite)")
        parent = self._path.parent
        if not parent.exists():
            raise LogWriteError(f"{self._path}: output directory {str(parent)!r} does not exist")
        if not parent.is_dir():
            raise LogWriteError(f"{self._path}: {str(parent)!r} is not a directory")
        partials.track(self._partial)  # removed by an interrupt from here on
        try:
            self._file = open(self._partial, "wb")  # noqa: SIM115 (closed in close/abort)
        except OSError as err:
            partials.untrack(self._partial)
            raise LogWriteError(
                f"{self._path}: cannot create {self._partial.name!r}: {_reason(err)}"
            ) from err
        try:
            self._mcap = Writer(
                self._file, chunk_size=_CHUNK_SIZE, compression=CompressionType.ZSTD
            )
            with self._writing("header"):
                self._mcap.start(
                    profile="ros2",
                    library=f"ratkf {__version__} (mcap-python {mcap.__version__})",
                )
                self._mcap.add_metadata(METADATA_NAME, record)
            # From here on only this thread touches the mcap Writer and the file: chunk
            # compression and file writes overlap the next image's tracking.
            self._thread = WriterThread(name="ratkf-mcap-writer")
        except BaseException:  # a signal while creating: no caller's with-block yet
            self._discard()
            raise

    # -- context manager -------------------------------------------------------------

    def __enter__(self) -> OutputWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # -- properties ------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The final output path."""
        return self._path

    @property
    def partial_path(self) -> Path:
        """The file written until :meth:`close` renames it to :attr:`path`."""
        return self._partial

    @property
    def nonfinite_dropped(self) -> Mapping[str, int]:
        """Rows left out so far because a value was not finite, per topic.

        Landmarks (``landmarks``, ``map``, ``cloud``, ``ellipsoids``), updates and replaced
        means (``diagnostics``), tracks (``/ratkf/tracks``) and whole messages
        (``/ratkf/camera_pose``, ``/tf``); topics with none are absent.
        """
        return dict(self._dropped)

    # -- writing ---------------------------------------------------------------------

    def copy_message(
        self,
        topic: str,
        msgtype: str,
        schema_text: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Copy one input message, its CDR bytes unchanged.

        One channel per topic and schema; one schema record per ``(msgtype, schema_text)``
        (a copied ``/tf`` whose definition text differs from the writer's own therefore
        gets its own channel on the same topic, each decodable with its schema).

        Args:
            topic: input topic, not in :data:`OUTPUT_NAMESPACE`.
            msgtype: ROS 2 type name, e.g. ``"sensor_msgs/msg/Image"``.
            schema_text: its ``ros2msg`` definition (ROS 1 inputs: convert with rosbags and
                :func:`ratkf_cli.output.typestore.schema_text`).
            data: the CDR-encoded message (with its 4-byte encapsulation header).
            log_time_ns: MCAP log time, ns since the epoch.
            publish_time_ns: MCAP publish time, ns; defaults to ``log_time_ns``.

        Raises:
            LogWriteError: the topic is reserved, a time is out of ``uint64`` range, or the
                write fails (the output is then aborted).
        """
        if is_output_topic(topic):
            raise LogWriteError(
                f"{self._path}: input topic {topic!r} is in the output namespace "
                f"{OUTPUT_NAMESPACE!r} and cannot be copied"
            )
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        for name, value in (("log_time", log_time_ns), ("publish_time", publish)):
            if not 0 <= int(value) < 2**64:
                raise LogWriteError(f"{self._path}: {topic}: {name} {value!r} ns out of range")
        with self._writing(topic):
            channel_id = self._channel(topic, msgtype, schema_text)
            self._add(channel_id, int(log_time_ns), bytes(data), int(publish), topic)

    def copy_metadata(self, name: str, metadata: Mapping[str, str]) -> None:
        """Copy one MCAP metadata record of the input, as stored.

        Args:
            name: record name; not :data:`METADATA_NAME`, which is this run's own record.
            metadata: its string keys and values.

        Raises:
            LogWriteError: the name is :data:`METADATA_NAME`, or the write fails (the
                output is then aborted).
            TypeError: a key or value is not a ``str``.
        """
        if name == METADATA_NAME:
            raise LogWriteError(
                f"{self._path}: input metadata record {name!r} would clash with the run's "
                "own record and cannot be copied"
            )
        record = dict(metadata)
        for key, value in record.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(f"metadata must map str to str, got {key!r}: {value!r}")
        writer, _file = self._open_parts()
        with self._writing(f"metadata {name!r}"):
            self._worker().call(writer.add_metadata, name, record)

    def copy_attachment(
        self, name: str, media_type: str, data: bytes, log_time_ns: int, create_time_ns: int
    ) -> None:
        """Copy one MCAP attachment of the input, as stored.

        Args:
            name: attachment name, e.g. ``"calibration.yaml"``.
            media_type: media type, e.g. ``"text/yaml"`` (may be empty).
            data: its bytes.
            log_time_ns: time it was recorded, ns.
            create_time_ns: time it was created, ns (0: unknown).

        Raises:
            LogWriteError: a time is out of ``uint64`` range, or the write fails (the
                output is then aborted).
        """
        for what, value in (("log_time", log_time_ns), ("create_time", create_time_ns)):
            if not 0 <= int(value) < 2**64:
                raise LogWriteError(
                    f"{self._path}: attachment {name!r}: {what} {value!r} ns out of range"
                )
        writer, _file = self._open_parts()
        payload, what = bytes(data), f"attachment {name!r}"
        with self._writing(what):
            self._worker().submit(
                writer.add_attachment,
                nbytes=len(payload),
                label=what,
                create_time=int(create_time_ns),
                log_time=int(log_time_ns),
                name=name,
                media_type=media_type,
                data=payload,
            )

    def write_frame(self, frame: FrameOutput) -> None:
        """Write every output message of one image (see ``formats/README.md``).

        All messages are built and serialised first, then written, so a bad value leaves
        the file without any message of the frame.

        Args:
            frame: the image's pose, tracks and per-method results.

        Raises:
            LogWriteError: a stamp does not fit ``builtin_interfaces/Time``, or the write
                fails (the output is then aborted).
            ValueError: a programming error: empty frame ids, invalid or repeated method
                names, arrays of inconsistent lengths.
        """
        self._check_open()
        if not frame.world_frame or not frame.camera_frame:
            raise ValueError(
                f"empty frame id: world {frame.world_frame!r}, camera {frame.camera_frame!r}"
            )
        names = [validate_method_name(m.method) for m in frame.methods]
        if len(set(names)) != len(names):
            raise ValueError(f"repeated method names in {names!r}")
        try:
            pending = self._build_frame(frame)
        except StampRangeError as err:
            raise LogWriteError(f"{self._path}: image at {frame.stamp_ns} ns: {err}") from err
        serialize = self._typestore.serialize_cdr
        encoded = [
            (topic, msgtype, msg if isinstance(msg, bytes) else bytes(serialize(msg, msgtype)))
            for topic, msgtype, msg in pending
        ]
        stamp = int(frame.stamp_ns)
        what = f"image at {stamp} ns"
        with self._writing(what):
            for topic, msgtype, data in encoded:
                channel_id = self._channel(topic, msgtype, self._own_schema(msgtype))
                self._add(channel_id, stamp, data, stamp, what)

    def write_map(self, stamp_ns: int, world_frame: str, method: str, table: LandmarkTable) -> None:
        """Write one more ``/ratkf/<m>/map`` message at ``stamp_ns`` (a part of a map whose
        parts share the log time; see ``formats/README.md``).

        Args:
            stamp_ns: the map's image stamp, ns (header stamp and log time).
            world_frame: frame of the positions.
            method: method name.
            table: the part's landmarks.

        Raises:
            LogWriteError: the stamp does not fit, or the write fails (the output is then
                aborted).
            ValueError: an invalid method name or an empty frame id.
        """
        self._check_open()
        if not world_frame:
            raise ValueError("empty world frame id")
        topic = method_topic(method, "map")
        stamp = int(stamp_ns)
        try:
            split_stamp_ns(stamp)
        except StampRangeError as err:
            raise LogWriteError(f"{self._path}: map at {stamp} ns: {err}") from err
        keep = finite_landmark_mask(table)
        data, dropped = cdr.landmark_array_cdr(
            self._typestore, stamp, world_frame, method, table, keep
        )
        self._count(topic, dropped)
        what = f"map at {stamp} ns"
        with self._writing(what):
            channel_id = self._channel(topic, _LANDMARKS, self._own_schema(_LANDMARKS))
            self._add(channel_id, stamp, data, stamp, what)

    def write_map_cloud(
        self,
        stamp_ns: int,
        world_frame: str,
        method: str,
        parts: Iterable[LandmarkTable],
        camera_center_w: NDArray[np.float64],
    ) -> None:
        """Write one ``/ratkf/<m>/map_cloud`` message: every landmark of ``parts`` in one
        PointCloud2 (layout as ``/ratkf/<m>/cloud``), built part by part so that only the
        points (28 bytes each) are held at once.

        Args:
            stamp_ns: the image stamp, ns (header stamp and log time).
            world_frame: frame of the positions.
            method: method name.
            parts: the map's landmarks, in tables.
            camera_center_w: ``(3,)`` camera centre at the image, world frame, m (for the
                converged colours).

        Raises:
            LogWriteError: the stamp does not fit, or the write fails.
            ValueError: an invalid method name or an empty frame id.
        """
        self._check_open()
        if not world_frame:
            raise ValueError("empty world frame id")
        topic = {"cloud": method_topic(method, "map_cloud")}
        stamp = int(stamp_ns)
        try:
            split_stamp_ns(stamp)
        except StampRangeError as err:
            raise LogWriteError(f"{self._path}: map cloud at {stamp} ns: {err}") from err
        first: Any = None
        data: list[NDArray[np.uint8]] = []
        for part in parts:
            _, _, msg = self._build_cloud(stamp, world_frame, part, topic, camera_center_w)
            first = msg if first is None else first
            data.append(msg.data)
        if first is None:
            return
        points = np.concatenate(data) if len(data) > 1 else data[0]
        width = points.size // first.point_step
        msg = dataclasses.replace(first, width=width, row_step=points.size, data=points)
        what = f"map cloud at {stamp} ns"
        with self._writing(what):
            payload = bytes(self._typestore.serialize_cdr(msg, _CLOUD))
            channel_id = self._channel(topic["cloud"], _CLOUD, self._own_schema(_CLOUD))
            self._add(channel_id, stamp, payload, stamp, what)

    def close(self) -> None:
        """Finish the MCAP (summary, footer), fsync it and rename it to :attr:`path`.

        Calling it again does nothing.

        Raises:
            LogWriteError: finishing or renaming fails, or ``path`` appeared meanwhile and
                ``force`` is false; the partial file is removed.
        """
        if self._closed:
            return
        writer, file = self._open_parts()
        try:
            with self._writing("finishing"):
                self._worker().call(writer.finish)
                self._stop_thread()
                file.flush()
                os.fsync(file.fileno())
                file.close()
                if not self._force and os.path.lexists(self._path):
                    self._discard()
                    raise LogWriteError(f"{self._path}: output exists (use --force to overwrite)")
                os.replace(self._partial, self._path)
        except BaseException:  # a signal while finishing: __exit__ does not abort then
            self._discard()
            raise
        partials.untrack(self._partial)
        self._closed = True
        self._file = None
        self._mcap = None
        _fsync_directory(self._path.parent)

    def abort(self) -> None:
        """Stop writing and remove the partial file; :attr:`path` is left untouched.

        Calling it again, or after :meth:`close`, does nothing.

        Raises:
            LogWriteError: the partial file cannot be removed.
        """
        if self._closed:
            return
        err = self._discard()
        if err is not None:
            raise LogWriteError(
                f"{self._path}: cannot remove {self._partial.name!r}: {_reason(err)}"
            ) from err

    # -- internals -------------------------------------------------------------------

    def _open_parts(self) -> tuple[Writer, IO[bytes]]:
        """The MCAP writer and its file; ``RuntimeError`` (a bug) once closed or aborted."""
        if self._closed or self._mcap is None or self._file is None:
            raise RuntimeError(f"{self._path}: output writer is closed")
        return self._mcap, self._file

    def _check_open(self) -> None:
        self._open_parts()

    def _worker(self) -> WriterThread:
        if self._thread is None:
            raise RuntimeError(f"{self._path}: output writer is closed")
        return self._thread

    def _stop_thread(self) -> None:
        """End the writer thread (queued writes are dropped; the running one finishes)."""
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.stop()

    @contextlib.contextmanager
    def _writing(self, what: str) -> Iterator[None]:
        """Turn an ``OSError`` into a :class:`LogWriteError` and discard the partial file."""
        try:
            yield
        except OSError as err:
            thread = self._thread
            if thread is not None and thread.error is err and thread.error_label:
                what = thread.error_label  # raised by an earlier write, on the writer thread
            self._discard()
            raise LogWriteError(f"{self._path}: write failed ({what}): {_reason(err)}") from err

    def _discard(self) -> OSError | None:
        """Close and delete the partial file; return the deletion error, if any."""
        self._closed = True
        self._stop_thread()  # before the file is closed under its feet
        self._mcap = None
        file, self._file = self._file, None
        if file is not None:
            # Closing flushes the buffer, which fails again on a full disk: the file is
            # being thrown away, so that error carries no information.
            with contextlib.suppress(OSError):
                file.close()
        try:
            self._partial.unlink()
        except FileNotFoundError:
            pass
        except OSError as err:
            return err
        partials.untrack(self._partial)
        return None

    def _own_schema(self, msgtype: str) -> str:
        text = self._own_schemas.get(msgtype)
        if text is None:
            text = self._own_schemas[msgtype] = schema_text(self._typestore, msgtype)
        return text

    def _channel(self, topic: str, msgtype: str, text: str) -> int:
        writer, _file = self._open_parts()
        schema_id = self._schemas.get((msgtype, text))
        if schema_id is None:
            schema_id = self._worker().call(
                writer.register_schema, name=msgtype, encoding="ros2msg", data=text.encode()
            )
            self._schemas[(msgtype, text)] = schema_id
        channel_id = self._channels.get((topic, schema_id))
        if channel_id is None:
            channel_id = self._worker().call(
                writer.register_channel, topic=topic, message_encoding="cdr", schema_id=schema_id
            )
            self._channels[(topic, schema_id)] = channel_id
        return channel_id

    def _add(
        self, channel_id: int, log_time_ns: int, data: bytes, publish_time_ns: int, what: str
    ) -> None:
        writer, _file = self._open_parts()
        sequence = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = sequence + 1
        self._worker().submit(
            writer.add_message,
            nbytes=len(data),
            label=what,
            channel_id=channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=publish_time_ns,
            sequence=sequence,
        )

    def _count(self, topic: str, dropped: int) -> None:
        if dropped:
            self._dropped[topic] = self._dropped.get(topic, 0) + dropped

    def _build_frame(self, frame: FrameOutput) -> list[tuple[str, str, Any]]:
        """Build ``(topic, msgtype, message)`` for every message of ``frame``.

        ``message`` is its CDR ``bytes`` from the encoders of :mod:`.cdr` (tested byte for
        byte against rosbags' ``serialize_cdr`` of the reference builders of the tests), or a
        rosbags message object (the cloud, whose point data is one array already).
        """
        ts = self._typestore
        stamp = int(frame.stamp_ns)
        split_stamp_ns(stamp)  # range check before anything is built
        world = frame.world_frame
        pending: list[tuple[str, str, Any]] = []

        poses = cdr.pose_messages_cdr(stamp, world, frame.camera_frame, frame.pose)
        if poses is None:
            self._count(CAMERA_POSE_TOPIC, 1)
            self._count(TF_TOPIC, 1)
        else:
            pose, tf = poses
            if frame.tf is None:
                pending.append((TF_TOPIC, _TF, tf))
            pending.append((CAMERA_POSE_TOPIC, _POSE, pose))
        if frame.tf:
            kept = tf_message.finite_links(frame.tf)
            self._count(TF_TOPIC, len(frame.tf) - len(kept))
            if kept:
                pending.append((TF_TOPIC, _TF, tf_message.tf_links_cdr(stamp, kept)))

        tracks = frame.tracks
        annotations, dropped = cdr.track_annotations_cdr(
            ts, stamp, tracks.ids, tracks.raw_px, tracks.tails_px, tracks.is_new
        )
        self._count(TRACKS_TOPIC, dropped)
        pending.append((TRACKS_TOPIC, _ANNOTATIONS, annotations))

        status_entries: list[tuple[str, FrameCounts, int, int]] = []
        for result in frame.methods:
            method = result.method
            topic = self._method_topics.get(method)
            if topic is None:
                topic = self._method_topics[method] = {
                    leaf: method_topic(method, leaf)
                    for leaf in (
                        "landmarks",
                        "diagnostics",
                        "map",
                        "retired",
                        "cloud",
                        "ellipsoids",
                    )
                }
            msg, dropped = cdr.landmark_array_cdr(ts, stamp, world, method, result.updated)
            self._count(topic["landmarks"], dropped)
            pending.append((topic["landmarks"], _LANDMARKS, msg))

            msg, dropped = cdr.frame_diagnostics_cdr(
                ts, stamp, frame.camera_frame, method, result.counts, result.batch
            )
            self._count(topic["diagnostics"], dropped)
            pending.append((topic["diagnostics"], _FRAME_DIAGNOSTICS, msg))

            if result.retired is not None and len(result.retired):
                keep = finite_landmark_mask(result.retired)
                msg, dropped = cdr.landmark_array_cdr(
                    ts, stamp, world, method, result.retired, keep
                )
                self._count(topic["retired"], dropped)
                pending.append((topic["retired"], _LANDMARKS, msg))
            if result.cloud is not None and len(result.cloud):
                pending.append(
                    self._build_cloud(stamp, world, result.cloud, topic, frame.pose.center_w)
                )
            if result.ellipsoids is not None:
                pending.append(
                    self._build_ellipsoids(
                        stamp, world, method, result.ellipsoids, frame.pose, topic
                    )
                )
            if result.map is not None:
                keep = finite_landmark_mask(result.map)
                msg, dropped = cdr.landmark_array_cdr(ts, stamp, world, method, result.map, keep)
                self._count(topic["map"], dropped)
                pending.append((topic["map"], _LANDMARKS, msg))

            # Landmarks so far: the running sum of `initialized`, raised to the size of the
            # latest map and to `diverged_total` so the diverged fraction stays in [0, 1].
            total = self._landmarks_total.get(method, 0) + int(result.counts.initialized)
            if result.map is not None:
                total = max(total, len(result.map))
            total = max(total, int(result.counts.diverged_total))
            self._landmarks_total[method] = total
            method_dropped = sum(self._dropped.get(t, 0) for t in topic.values())
            status_entries.append((method, result.counts, total, method_dropped))

        pending.append(
            (
                DIAGNOSTICS_TOPIC,
                _DIAGNOSTICS,
                cdr.diagnostics_array_cdr(
                    stamp, frame.image_topic, status_entries, frame.skipped, frame.health or None
                ),
            )
        )
        return pending

    def _build_cloud(
        self,
        stamp: int,
        world: str,
        table: LandmarkTable,
        topic: dict[str, str],
        camera_center_w: NDArray[np.float64],
    ) -> tuple[str, str, Any]:
        """The cloud message of ``table``'s finite rows (faded where not converged as seen
        from the camera at ``camera_center_w``, ``(3,)`` world frame, m)."""
        keep = finite_landmark_mask(table)
        idx = np.flatnonzero(keep)
        sigma_max = np.zeros(len(table))
        if idx.size:  # the largest eigenvalue alone (no eigenvectors: a cheaper LAPACK call)
            cov = table.covariances.take(idx, axis=0)
            largest = np.linalg.eigvalsh(0.5 * (cov + cov.transpose(0, 2, 1)))[:, 2]
            sigma_max[idx] = np.sqrt(np.clip(largest, 0.0, None))
        converged = keep & converged_mask(table.positions_xyz, sigma_max, camera_center_w)
        msg, dropped = cloud(self._typestore, stamp, world, table, keep, sigma_max, converged)
        self._count(topic["cloud"], int(keep.size - idx.size) + dropped)
        return topic["cloud"], _CLOUD, msg

    def _build_ellipsoids(
        self,
        stamp: int,
        world: str,
        method: str,
        table: LandmarkTable,
        pose: CameraPose,
        topic: dict[str, str],
    ) -> tuple[str, str, Any]:
        """The ellipsoid markers of ``table``'s finite, converged rows.

        Eigen-decompose the finite rows whose covariance changed since the previous
        message; the other rows stay zero and are never read.
        """
        keep = finite_landmark_mask(table)
        self._count(topic["ellipsoids"], int(keep.size - np.count_nonzero(keep)))
        cache = self._ellipsoids.get(topic["ellipsoids"])
        if cache is None:
            cache = self._ellipsoids[topic["ellipsoids"]] = EllipsoidCache()
        eigenvalues, quat_xyzw, sigma_max = cache.geometry(table.ids, table.covariances, keep)
        keep &= converged_mask(table.positions_xyz, sigma_max, pose.center_w)
        markers = cdr.ellipsoid_markers_cdr(
            self._typestore, stamp, world, method, table, keep, eigenvalues, quat_xyzw
        )
        return topic["ellipsoids"], _MARKERS, markers


def _reason(err: OSError) -> str:
    """The human part of an ``OSError`` (``"No space left on device"``)."""
    return err.strerror or str(err)


def _fsync_directory(directory: Path) -> None:
    """Make the rename durable (best effort: some file systems refuse fsync on a directory)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # EINVAL on file systems without directory fsync; the data itself is synced
    finally:
        os.close(fd)
