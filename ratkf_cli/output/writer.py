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
order, with at most 4 MiB of messages waiting. A write error there (e.g. a full disk) is
raised by the next call of this writer, and aborts it like any other write error.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import IO

import mcap
import numpy as np
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

from ratkf_cli import __version__
from ratkf_cli.atomic import AtomicFile
from ratkf_cli.errors import LogWriteError, write_failed
from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.output.conventions import StampRangeError
from ratkf_cli.output.frame_messages import (
    FrameMessages,
    FrameOutput,
    Message,
    MethodFrame,
    TrackOverlay,
)
from ratkf_cli.output.mcap_channels import McapChannels
from ratkf_cli.output.typestore import output_typestore
from ratkf_cli.output.writer_thread import WriterThread
from ratkf_cli.topics import (
    CAMERA_POSE_TOPIC,
    DIAGNOSTICS_TOPIC,
    OUTPUT_NAMESPACE,
    TF_TOPIC,
    TRACKS_TOPIC,
    is_output_topic,
    method_topic,
)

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

#: Name of the MCAP metadata record holding the run configuration.
METADATA_NAME = "ratkf"

_CHUNK_SIZE = 4 * 1024 * 1024  # bytes of uncompressed messages per zstd chunk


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
        self._target = AtomicFile(self._path)
        self._force = force
        self._file: IO[bytes] | None = None
        self._mcap: Writer | None = None
        self._thread: WriterThread | None = None
        self._closed = False
        self._typestore = output_typestore()
        self._records = McapChannels(self._typestore)
        self._messages = FrameMessages(self._typestore, self._path.parent)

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
        try:
            self._file = self._target.open()
        except OSError as err:
            raise LogWriteError(
                f"{self._path}: cannot create {self._target.partial.name!r}: {_reason(err)}"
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
        return self._target.partial

    @property
    def nonfinite_dropped(self) -> Mapping[str, int]:
        """Rows left out so far because a value was not finite, per topic.

        Landmarks (``landmarks``, ``map``, ``cloud``, ``ellipsoids``), updates and replaced
        means (``diagnostics``), tracks (``/ratkf/tracks``) and whole messages
        (``/ratkf/camera_pose``, ``/tf``); topics with none are absent.
        """
        return self._messages.nonfinite_dropped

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
            message = (bytes(data), int(log_time_ns), int(publish))
            self._add(topic, msgtype, schema_text, message, topic)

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
        what = f"image at {int(frame.stamp_ns)} ns"
        try:
            with self._writing(what):  # the retired points' spool is on the output's disk
                encoded = self._messages.frame(frame)
        except StampRangeError as err:
            raise LogWriteError(f"{self._path}: image at {frame.stamp_ns} ns: {err}") from err
        self._write_all(encoded, int(frame.stamp_ns), what)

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
        stamp = int(stamp_ns)
        try:
            message = self._messages.map_part(stamp, world_frame, method, table)
        except StampRangeError as err:
            raise LogWriteError(f"{self._path}: map at {stamp} ns: {err}") from err
        self._write_all([message], stamp, f"map at {stamp} ns")

    def write_map_cloud(
        self,
        stamp_ns: int,
        world_frame: str,
        method: str,
        active: LandmarkTable,
        camera_center_w: NDArray[np.float64],
    ) -> None:
        """Write one ``/ratkf/<m>/map_cloud`` message at ``stamp_ns`` (log time): every
        landmark written on ``/ratkf/<m>/retired`` so far, then ``active``'s, in one
        PointCloud2 (arguments: :meth:`FrameMessages.map_cloud
        <ratkf_cli.output.frame_messages.FrameMessages.map_cloud>`).

        Raises:
            LogWriteError: the stamp does not fit, or the write fails.
            ValueError: an invalid method name or an empty frame id.
        """
        self._check_open()
        stamp = int(stamp_ns)
        try:
            with self._writing(f"map cloud at {stamp} ns"):  # reads the retired points' spool
                message = self._messages.map_cloud(
                    stamp, world_frame, method, active, camera_center_w
                )
        except StampRangeError as err:
            raise LogWriteError(f"{self._path}: map cloud at {stamp} ns: {err}") from err
        self._write_all([message], stamp, f"map cloud at {stamp} ns")

    def close(self) -> None:
        """Finish the MCAP (summary, footer), fsync it and rename it to :attr:`path`.

        Calling it again does nothing.

        Raises:
            LogWriteError: finishing or renaming fails, or ``path`` appeared meanwhile and
                ``force`` is false; the partial file is removed.
        """
        if self._closed:
            return
        writer, _file = self._open_parts()
        try:
            with self._writing("finishing"):
                self._worker().call(writer.finish)
                self._stop_thread()
                self._file = None
                if not self._target.commit(overwrite=self._force):
                    self._discard()
                    raise LogWriteError(f"{self._path}: output exists (use --force to overwrite)")
        except BaseException:  # a signal while finishing: __exit__ does not abort then
            self._discard()
            raise
        self._closed = True
        self._mcap = None
        self._messages.close()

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
                f"{self._path}: cannot remove {self._target.partial.name!r}: {_reason(err)}"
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
            raise write_failed(self._path, what, err) from err

    def _discard(self) -> OSError | None:
        """Close and delete the partial file; return the deletion error, if any."""
        self._closed = True
        self._stop_thread()  # before the file is closed under its feet
        self._messages.close()
        self._mcap = None
        self._file = None
        return self._target.discard()

    def _write_all(self, messages: list[Message], stamp: int, what: str) -> None:
        """Write ``messages`` at log and publish time ``stamp`` (ns), in order."""
        with self._writing(what):
            for topic, msgtype, data in messages:
                text = self._records.own_schema(msgtype)
                self._add(topic, msgtype, text, (data, stamp, stamp), what)

    def _add(
        self, topic: str, msgtype: str, text: str, message: tuple[bytes, int, int], what: str
    ) -> None:
        """Queue ``(cdr, log_time_ns, publish_time_ns)`` on ``topic`` (:class:`McapChannels`)."""
        writer, _file = self._open_parts()
        self._records.add(writer, self._worker(), topic, msgtype, text, message, what)


def _reason(err: OSError) -> str:
    """The human part of an ``OSError`` (``"No space left on device"``)."""
    return err.strerror or str(err)
