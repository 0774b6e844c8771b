"""What each output topic's message of an image is made of (the publication builders).

:class:`FrameMessages` turns one image's results (:class:`FrameOutput`) into the CDR
bytes of every message the writer writes for it, and a map (or its cloud) into the bytes
of one more message; it keeps the running state those messages need (topic names per
method, landmarks so far, rows left out for a non-finite value, the ellipsoid caches).
How the messages reach the file (channels, schemas, the writer thread, the partial file)
is :class:`~ratkf_cli.output.writer.OutputWriter`'s part. Which landmarks go on which
topic and when is :mod:`ratkf_cli.output.publication`'s policy.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ratkf_cli import topics
from ratkf_cli.estimation.records import FrameCounts, LandmarkTable, UpdateBatch
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.health.verdict import Health
from ratkf_cli.logio.records import StaticTransform
from ratkf_cli.output import cdr, tf_message
from ratkf_cli.output.cloud import cloud_cdr
from ratkf_cli.output.cloud_rows import CloudRows, CloudSpool, cloud_rows
from ratkf_cli.output.conventions import split_stamp_ns
from ratkf_cli.output.ellipsoid_cache import EllipsoidCache, cannot_converge
from ratkf_cli.output.ellipsoids import converged_mask
from ratkf_cli.output.finite_rows import finite_landmark_mask

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["FrameMessages", "FrameOutput", "MethodFrame", "Message", "TrackOverlay"]

LANDMARKS = "ratkf_msgs/msg/LandmarkArray"
FRAME_DIAGNOSTICS = "ratkf_msgs/msg/FrameDiagnostics"
CLOUD = "sensor_msgs/msg/PointCloud2"
MARKERS = "visualization_msgs/msg/MarkerArray"
ANNOTATIONS = "foxglove_msgs/msg/ImageAnnotations"
POSE = "geometry_msgs/msg/PoseStamped"
TF = "tf2_msgs/msg/TFMessage"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"

#: One message to write: ``(topic, msgtype, CDR bytes)``.
Message = tuple[str, str, bytes]

#: The leaves written with each image (``map_cloud`` is written at the end only, and its
#: rows left out do not count in the method's ``nonfinite_dropped``).
_FRAME_LEAVES = ("landmarks", "diagnostics", "map", "retired", "cloud", "ellipsoids")

#: Points read back from a :class:`CloudSpool` at once (28 bytes each are kept).
_SPOOL_PART_POINTS = 10_000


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


class FrameMessages:
    """The messages of each image, built from plain records (one per output writer).

    Example::

        messages = FrameMessages(output_typestore())
        for topic, msgtype, data in messages.frame(frame):
            ...  # write data on topic
    """

    def __init__(self, typestore: Typestore, directory: Path | None = None) -> None:
        """Start with no image built yet.

        Args:
            typestore: the output type store (:func:`~ratkf_cli.output.output_typestore`).
            directory: where the retired landmarks' cloud points wait for ``map_cloud``
                (a temporary file per method; ``None``: the system's temporary directory).
        """
        self._typestore = typestore
        self._directory = directory
        self._cloud_spools: dict[str, CloudSpool] = {}  # per method: the retired points
        self._method_topics: dict[str, dict[str, str]] = {}
        self._landmarks_total: dict[str, int] = {}
        self._dropped: dict[str, int] = {}
        self._ellipsoids: dict[str, EllipsoidCache] = {}  # per topic: the previous message

    def close(self) -> None:
        """Delete the spooled cloud points; calling it again does nothing."""
        spools, self._cloud_spools = self._cloud_spools, {}
        for spool in spools.values():
            spool.close()

    @property
    def nonfinite_dropped(self) -> Mapping[str, int]:
        """Rows left out so far because a value was not finite, per topic (see
        :attr:`ratkf_cli.output.writer.OutputWriter.nonfinite_dropped`)."""
        return dict(self._dropped)

    def frame(self, frame: FrameOutput) -> list[Message]:
        """Every message of one image (see ``formats/README.md``), in writing order.

        Args:
            frame: the image's pose, tracks and per-method results.

        Returns:
            ``(topic, msgtype, cdr)`` per message: CDR from the encoders of
            :mod:`ratkf_cli.output.cdr` (tested byte for byte against rosbags'
            ``serialize_cdr`` of the reference builders of the tests), the cloud
            serialised by rosbags (its point data is one array already).

        Raises:
            StampRangeError: a stamp does not fit ``builtin_interfaces/Time``.
            ValueError: a programming error: empty frame ids, invalid or repeated method
                names, arrays of inconsistent lengths.
        """
        if not frame.world_frame or not frame.camera_frame:
            raise ValueError(
                f"empty frame id: world {frame.world_frame!r}, camera {frame.camera_frame!r}"
            )
        names = [topics.validate_method_name(m.method) for m in frame.methods]
        if len(set(names)) != len(names):
            raise ValueError(f"repeated method names in {names!r}")
        stamp = int(frame.stamp_ns)
        split_stamp_ns(stamp)  # range check before anything is built
        pending = self._pose_messages(frame)
        tracks = frame.tracks
        annotations, dropped = cdr.track_annotations_cdr(
            self._typestore, stamp, tracks.ids, tracks.raw_px, tracks.tails_px, tracks.is_new
        )
        self._count(topics.TRACKS_TOPIC, dropped)
        pending.append((topics.TRACKS_TOPIC, ANNOTATIONS, annotations))
        status_entries: list[tuple[str, FrameCounts, int, int]] = []
        retired: list[tuple[str, CloudRows]] = []
        for result in frame.methods:
            pending += self._method_messages(frame, result, retired)
            status_entries.append(self._status_entry(result))
        status = cdr.diagnostics_array_cdr(
            stamp, frame.image_topic, status_entries, frame.skipped, frame.health or None
        )
        pending.append((topics.DIAGNOSTICS_TOPIC, DIAGNOSTICS, status))
        for method, rows in retired:  # the frame is built: its retired points are final
            spool = self._cloud_spools.get(method)
            if spool is None:
                spool = self._cloud_spools[method] = CloudSpool(self._directory)
            spool.append(rows)
        return pending

    def map_part(
        self, stamp_ns: int, world_frame: str, method: str, table: LandmarkTable
    ) -> Message:
        """One more ``/ratkf/<m>/map`` message (a part of a map whose parts share the log
        time; see ``formats/README.md``) of ``table``'s landmarks in ``world_frame``.

        Raises:
            StampRangeError: a stamp does not fit ``builtin_interfaces/Time``.
            ValueError: an invalid method name or an empty frame id.
        """
        topic = topics.map_topic(method)
        stamp = _map_stamp(stamp_ns, world_frame)
        keep = finite_landmark_mask(table)
        data, dropped = cdr.landmark_array_cdr(
            self._typestore, stamp, world_frame, method, table, keep
        )
        self._count(topic, dropped)
        return topic, LANDMARKS, data

    def map_cloud(
        self,
        stamp_ns: int,
        world_frame: str,
        method: str,
        active: LandmarkTable,
        camera_center_w: NDArray[np.float64],
    ) -> Message:
        """One ``/ratkf/<m>/map_cloud`` message: in one PointCloud2 (layout as
        ``/ratkf/<m>/cloud``), every landmark written on ``/ratkf/<m>/retired`` so far, in
        that order, then ``active``'s. The retired ones' points were made when they were
        written and are only coloured here (read back in parts, only the points, 28 bytes
        each, held at once).

        Args:
            stamp_ns: the image stamp, ns (header stamp).
            world_frame: frame of the positions.
            method: method name.
            active: the landmarks still tracked.
            camera_center_w: ``(3,)`` camera centre at the image, world frame, m (for the
                converged colours).

        Raises:
            StampRangeError: a stamp does not fit ``builtin_interfaces/Time``.
            ValueError: an invalid method name or an empty frame id.
        """
        topic = topics.map_cloud_topic(method)
        stamp = _map_stamp(stamp_ns, world_frame)
        rows = cloud_rows(active)
        spool = self._cloud_spools.get(method)
        parts = [] if spool is None else spool.parts(_SPOOL_PART_POINTS)
        size = (0 if spool is None else len(spool)) + rows.points.shape[0]
        points = np.empty(size * rows.points.dtype.itemsize, dtype=np.uint8)  # filled in turn
        at = 0
        for part in itertools.chain(parts, [rows]):
            data = part.data(camera_center_w)
            points[at : at + data.size] = data
            at += data.size
        self._count(topic, (0 if spool is None else spool.dropped) + rows.dropped)
        return topic, CLOUD, cloud_cdr(stamp, world_frame, points)

    # -- internals -------------------------------------------------------------------

    def _count(self, topic: str, dropped: int) -> None:
        if dropped:
            self._dropped[topic] = self._dropped.get(topic, 0) + dropped

    def _topics(self, method: str) -> dict[str, str]:
        """``leaf -> topic`` of the method's per-image topics (built once per method)."""
        names = self._method_topics.get(method)
        if names is None:
            names = self._method_topics[method] = {
                leaf: topics.method_topic(method, leaf) for leaf in _FRAME_LEAVES
            }
        return names

    def _pose_messages(self, frame: FrameOutput) -> list[Message]:
        """``/tf`` (the planned links, or ``world → camera`` at the pose when
        ``frame.tf`` is ``None``) and ``/ratkf/camera_pose``; a non-finite pose or link is
        left out and counted."""
        stamp = int(frame.stamp_ns)
        pending: list[Message] = []
        poses = cdr.pose_messages_cdr(stamp, frame.world_frame, frame.camera_frame, frame.pose)
        if poses is None:
            self._count(topics.CAMERA_POSE_TOPIC, 1)
            self._count(topics.TF_TOPIC, 1)
        else:
            pose, tf = poses
            if frame.tf is None:
                pending.append((topics.TF_TOPIC, TF, tf))
            pending.append((topics.CAMERA_POSE_TOPIC, POSE, pose))
        if frame.tf:
            kept = tf_message.finite_links(frame.tf)
            self._count(topics.TF_TOPIC, len(frame.tf) - len(kept))
            if kept:
                pending.append((topics.TF_TOPIC, TF, tf_message.tf_links_cdr(stamp, kept)))
        return pending

    def _method_messages(
        self, frame: FrameOutput, result: MethodFrame, retired: list[tuple[str, CloudRows]]
    ) -> list[Message]:
        """One method's messages of the image: landmarks, diagnostics, then (when given)
        retired, cloud, ellipsoids and map; the retired landmarks' cloud points are added
        to ``retired`` (for the spool of ``map_cloud``)."""
        ts, stamp, world, method = (
            self._typestore,
            int(frame.stamp_ns),
            frame.world_frame,
            result.method,
        )
        topic = self._topics(method)
        pending: list[Message] = []
        msg, dropped = cdr.landmark_array_cdr(ts, stamp, world, method, result.updated)
        self._count(topic["landmarks"], dropped)
        pending.append((topic["landmarks"], LANDMARKS, msg))

        msg, dropped = cdr.frame_diagnostics_cdr(
            ts, stamp, frame.camera_frame, method, result.counts, result.batch
        )
        self._count(topic["diagnostics"], dropped)
        pending.append((topic["diagnostics"], FRAME_DIAGNOSTICS, msg))

        retired_keep = None
        if result.retired is not None and len(result.retired):
            retired_keep = finite_landmark_mask(result.retired)
            msg, dropped = cdr.landmark_array_cdr(
                ts, stamp, world, method, result.retired, retired_keep
            )
            self._count(topic["retired"], dropped)
            pending.append((topic["retired"], LANDMARKS, msg))
        cloud = None
        if result.cloud is not None and len(result.cloud):
            same_rows = result.cloud is result.retired  # (every image but the last)
            cloud = cloud_rows(result.cloud, retired_keep if same_rows else None)
            self._count(topic["cloud"], cloud.dropped)
            points = cloud.data(frame.pose.center_w)
            pending.append((topic["cloud"], CLOUD, cloud_cdr(stamp, world, points)))
        if result.retired is not None and len(result.retired):
            same = cloud is not None and result.cloud is result.retired
            rows = cloud if same and cloud else cloud_rows(result.retired, retired_keep)
            retired.append((method, rows))
        if result.ellipsoids is not None:
            markers = self._ellipsoids_cdr(
                stamp, world, method, result.ellipsoids, frame.pose, topic["ellipsoids"]
            )
            pending.append((topic["ellipsoids"], MARKERS, markers))
        if result.map is not None:
            keep = finite_landmark_mask(result.map)
            msg, dropped = cdr.landmark_array_cdr(ts, stamp, world, method, result.map, keep)
            self._count(topic["map"], dropped)
            pending.append((topic["map"], LANDMARKS, msg))
        return pending

    def _status_entry(self, result: MethodFrame) -> tuple[str, FrameCounts, int, int]:
        """``(method, counts, landmarks_total, nonfinite_dropped)`` of ``/diagnostics``.

        Landmarks so far: the running sum of ``initialized``, raised to the size of the
        latest map and to ``diverged_total`` so the diverged fraction stays in [0, 1].
        """
        method = result.method
        total = self._landmarks_total.get(method, 0) + int(result.counts.initialized)
        if result.map is not None:
            total = max(total, len(result.map))
        total = max(total, int(result.counts.diverged_total))
        self._landmarks_total[method] = total
        method_dropped = sum(self._dropped.get(t, 0) for t in self._topics(method).values())
        return method, result.counts, total, method_dropped

    def _ellipsoids_cdr(
        self,
        stamp: int,
        world: str,
        method: str,
        table: LandmarkTable,
        pose: CameraPose,
        topic: str,
    ) -> bytes:
        """The ellipsoid markers of ``table``'s finite, converged rows.

        Eigen-decompose the finite rows that may be converged (not
        :func:`~ratkf_cli.output.ellipsoid_cache.cannot_converge`) whose covariance changed
        since the previous message on ``topic``; the other rows stay zero and are never
        read.
        """
        keep = finite_landmark_mask(table)
        self._count(topic, int(keep.size - np.count_nonzero(keep)))
        cache = self._ellipsoids.get(topic)
        if cache is None:
            cache = self._ellipsoids[topic] = EllipsoidCache()
        # rows sure not to be converged are not drawn: not decomposed either
        keep &= ~cannot_converge(table.positions_xyz, table.covariances, pose.center_w)
        eigenvalues, quat_xyzw, sigma_max = cache.geometry(table.ids, table.covariances, keep)
        keep &= converged_mask(table.positions_xyz, sigma_max, pose.center_w)
        return cdr.ellipsoid_markers_cdr(
            self._typestore, stamp, world, method, table, keep, eigenvalues, quat_xyzw
        )


def _map_stamp(stamp_ns: int, world_frame: str) -> int:
    """``stamp_ns`` as an int, checked to fit ``builtin_interfaces/Time``, with a frame.

    Raises:
        StampRangeError: it does not fit.
        ValueError: ``world_frame`` is empty.
    """
    if not world_frame:
        raise ValueError("empty world frame id")
    stamp = int(stamp_ns)
    split_stamp_ns(stamp)
    return stamp
