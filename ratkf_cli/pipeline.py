"""``ratkf run`` as a library call: read, synchronise, track, estimate, write.

One streaming pass over the log in log-time order with bounded memory: images wait in a
short queue until a pose after their stamp has arrived, then are decoded, tracked and fed
to every filter method, and the results are written as they are produced.

Decoding and tracking run on threads of their own, one image ahead: while OpenCV tracks
image k (it releases the GIL), a decoding thread turns image k+1 into grey and the main
thread runs the filters and writes the output of image k−1. Tracking is the critical
path of a run, so nothing else is left on its thread. Every result is consumed in image
order on the main thread, so a run is as deterministic as a sequential one (the
filters, the output and every count see the same sequence of events, whatever the
timing).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections import Counter, deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli import __version__
from ratkf_cli.config import DEFAULT_POSE_SIGMA, RunConfig, pose_sigma_covariance
from ratkf_cli.errors import LogReadError, MissingInputError, RatkfError, SyncError
from ratkf_cli.estimation import LandmarkFilterBank, make_filter
from ratkf_cli.estimation.records import FLAG_CORRECTED
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.health import Health, MethodStats, RunFacts, TrackStats, judge
from ratkf_cli.logio import adapters
from ratkf_cli.logio.intrinsics import load_intrinsics
from ratkf_cli.logio.reader import Log, open_log
from ratkf_cli.logio.records import RawMessage, StaticTransform
from ratkf_cli.logio.topics import TopicSelection, dynamic_tf_topics, select_topics
from ratkf_cli.output.publication import (
    MapSnapshot,
    MethodPublication,
    concat_tables,
    ellipsoids_due,
)
from ratkf_cli.output.writer import (
    METADATA_NAME,
    FrameOutput,
    MethodFrame,
    OutputWriter,
    TrackOverlay,
    is_output_topic,
)
from ratkf_cli.provenance import PROVENANCE_KEY, provenance
from ratkf_cli.sync.poses import LookupStatus, PoseBuffer
from ratkf_cli.sync.tf_chain import TfChainPoses
from ratkf_cli.sync.tf_output import OutputTfPlanner
from ratkf_cli.sync.tf_tree import StaticTfTree
from ratkf_cli.tracking import Tracker, TrackFrame, choose_tracker, make_tracker

__all__ = ["MethodSummary", "ProgressCallback", "RunSummary", "TracksCallback", "run"]

#: ``progress(done_ns, total_ns)``: log time covered so far and the log's duration, ns.
ProgressCallback = Callable[[int, int], None]

#: ``on_tracks(pose, tracks)``: the camera pose and the tracks of each processed image, in
#: image order (the sightings every method was given), e.g. to score them offline.
TracksCallback = Callable[[CameraPose, TrackFrame], None]

#: Images waiting for a later pose; older ones are dropped as ``after_pose_range``.
MAX_PENDING_IMAGES = 256

#: Images decoded and tracked ahead of the one being estimated and written.
TRACK_AHEAD = 1

#: Skip reasons that cost an image (reported by the ``images_skipped`` health finding).
IMAGE_SKIP_REASONS = frozenset(
    {
        "bad_image",
        "before_camera_info",
        "after_pose_range",
        "before_pose_range",
        "pose_gap",
        "no_extrinsic",
        "image_duplicate",
        "image_out_of_order",
        "image_size_mismatch",
        "bad_image_encoding",
    }
)


@dataclass(slots=True)
class MethodSummary:
    """Totals of one method over a run."""

    method: str
    landmarks: int = 0
    updates: int = 0
    corrected: int = 0
    rejected: int = 0
    diverged: int = 0
    r_sum: float = 0.0
    health: Health = field(default_factory=Health)

    @property
    def mean_r(self) -> float:
        """Mean correction coefficient over applied updates (1.0 when none)."""
        return self.r_sum / self.updates if self.updates else 1.0

    def to_dict(self) -> dict[str, object]:
        """JSON-ready figures."""
        return {
            "method": self.method,
            "landmarks": self.landmarks,
            "updates": self.updates,
            "corrected": self.corrected,
            "rejected": self.rejected,
            "diverged": self.diverged,
            "mean_r": self.mean_r,
            "health": self.health.to_dict(),
        }


@dataclass(slots=True)
class RunSummary:
    """What a run did; printed as a table by the CLI and as ``--json``.

    ``messages_copied``, ``attachments_copied`` and ``metadata_copied`` count the input
    messages, MCAP attachments and MCAP metadata records copied into the output.
    """

    input_path: str
    output_path: str
    topics: TopicSelection | None = None
    images_total: int = 0
    images_processed: int = 0
    messages_copied: int = 0
    attachments_copied: int = 0
    metadata_copied: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    first_skip: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    methods: dict[str, MethodSummary] = field(default_factory=dict)
    elapsed_s: float = 0.0
    tracker: str = ""
    tracker_reason: str = ""

    def skip(self, reason: str, detail: str) -> None:
        """Count one skipped message (or input record); the first of each reason keeps
        its detail."""
        self.skipped[reason] += 1
        self.first_skip.setdefault(reason, detail)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready summary (stable keys)."""
        return {
            "input": self.input_path,
            "output": self.output_path,
            "topics": dataclasses.asdict(self.topics) if self.topics else None,
            "images_total": self.images_total,
            "images_processed": self.images_processed,
            "messages_copied": self.messages_copied,
            "attachments_copied": self.attachments_copied,
            "metadata_copied": self.metadata_copied,
            "skipped": dict(sorted(self.skipped.items())),
            "first_skip": dict(sorted(self.first_skip.items())),
            "warnings": list(self.warnings),
            "tracker": self.tracker,
            "tracker_reason": self.tracker_reason,
            "methods": [m.to_dict() for m in self.methods.values()],
            "elapsed_s": self.elapsed_s,
        }


class _Run:
    """State of one run (kept out of the public API)."""

    def __init__(self, config: RunConfig, log: Log, writer: OutputWriter, summary: RunSummary):
        self.config = config
        self.log = log
        self.writer = writer
        self.summary = summary
        self.camera: CameraModel | None = None
        self.tracker: Tracker | None = None
        self.tf = StaticTfTree()
        max_gap_ns = int(config.max_pose_gap_s * 1e9)
        self.poses: PoseBuffer | TfChainPoses = (
            TfChainPoses(*config.pose_tf, self.tf, max_gap_ns)
            if config.pose_tf is not None
            else PoseBuffer(max_gap_ns)
        )
        self.pose_cov = config.pose_sigma_covariance
        self.default_pose_cov = pose_sigma_covariance(DEFAULT_POSE_SIGMA)
        self.default_pose_noise_used = False
        self.intrinsics: CameraModel | None = None
        self.extrinsic: RigidTransform | None = config.extrinsic_transform
        self.extrinsic_problem = "no /tf_static chain to the camera frame yet"
        self.world_frame = ""
        self.body_frame = ""  # the pose's frame when the pose source names no child frame
        self.tf_out = OutputTfPlanner(self.tf, config.copy_input)
        self.pending: deque[_PendingImage] = deque()
        self.last_image_ns: int | None = None
        self.banks: list[LandmarkFilterBank] = [
            make_filter(m, config.filter) for m in config.methods
        ]
        self.held: FrameOutput | None = None
        self.held_snapshots: list[MapSnapshot | None] = []
        self.held_displays: list[MapSnapshot | None] = []  # for /ratkf/<m>/map_cloud
        self.ellipsoids_ns: int | None = None  # stamp of the latest ellipsoids
        # retired landmarks wait on disk next to the output for the final map
        self.publications = [MethodPublication(config.output_path.parent) for _ in config.methods]
        self.schemas: dict[str, str] = {}
        # decoding and tracking, one image ahead of the filters (see the module docstring)
        self.decoding = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ratkf-decoder")
        self.tracking = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ratkf-tracker")
        self.in_flight: deque[_InFlight] = deque()
        self.on_tracks: TracksCallback | None = None
        for m in config.methods:
            summary.methods[m] = MethodSummary(m)
        self.health_stats = {m: MethodStats() for m in config.methods}
        self.track_stats = TrackStats()

    # -- input messages -------------------------------------------------------------------
    def _decode(self, raw: RawMessage) -> Any:
        """The decoded message; bytes that do not decode are one bad message, a
        :class:`~ratkf_cli.logio.adapters.MessageError` (``undecodable``) to count."""
        try:
            return self.log.decode(raw)
        except LogReadError as err:
            raise adapters.MessageError("undecodable", str(err)) from err

    def on_camera_info(self, raw: RawMessage) -> None:
        if self.camera is not None:
            return
        try:
            self.camera = adapters.camera_model_from_info(self._decode(raw))
        except adapters.MessageError as err:
            self.summary.skip(err.reason, f"{raw.topic} at {raw.log_time_ns} ns: {err}")
            return
        self.drain(final=False)

    def on_tf_static(self, raw: RawMessage) -> None:
        try:
            for link in adapters.transforms_from_tf(self._decode(raw)):
                self.tf.add(link)
        except adapters.MessageError as err:
            self.summary.skip(err.reason, f"{raw.topic} at {raw.log_time_ns} ns: {err}")

    def on_tf_dynamic(self, raw: RawMessage) -> None:
        """A dynamic tf message when the pose is a frame pair (``--pose-tf``)."""
        assert isinstance(self.poses, TfChainPoses)  # handler only registered then
        try:
            links = adapters.stamped_transforms_from_tf(self._decode(raw))
        except adapters.MessageError as err:
            self.summary.skip(err.reason, f"{raw.topic} at {raw.log_time_ns} ns: {err}")
            return
        for stamp, link in links:
            if self.config.copy_input:
                self.tf_out.add_dynamic(link.parent, link.child)
            reason = self.poses.add(stamp, link)
            if reason is not None:
                self.summary.skip(
                    reason, f"{raw.topic} {link.parent} -> {link.child} at {stamp} ns"
                )
        if not self.world_frame:
            self.world_frame = self.poses.parent
        self.drain(final=False)

    def on_tf_copied(self, raw: RawMessage) -> None:
        """A copied dynamic tf message that is not the pose source: its links join the
        output's tf tree (see :mod:`ratkf_cli.sync.tf_output`)."""
        if raw.serialization not in ("cdr", "ros1"):
            return  # not copied (see copy)
        try:
            for link in adapters.transforms_from_tf(self._decode(raw)):
                self.tf_out.add_dynamic(link.parent, link.child)
        except adapters.MessageError as err:
            self.summary.skip(err.reason, f"{raw.topic} at {raw.log_time_ns} ns: {err}")

    def on_pose(self, raw: RawMessage) -> None:
        try:
            pose = adapters.pose_from_message(self._decode(raw))
        except adapters.MessageError as err:
            self.summary.skip(err.reason, f"{raw.topic} at {raw.log_time_ns} ns: {err}")
            return
        if self.pose_cov is not None:  # --pose-sigma replaces the source's covariance
            pose = dataclasses.replace(pose, covariance=self.pose_cov)
        elif pose.covariance is None:  # never perfect: the documented default pose noise
            self._default_pose_noise(raw.topic, raw.msgtype)
            pose = dataclasses.replace(pose, covariance=self.default_pose_cov)
        assert isinstance(self.poses, PoseBuffer)  # handler only registered then
        reason = self.poses.add(pose)
        if reason is not None:
            self.summary.skip(reason, f"{raw.topic} at {pose.stamp_ns} ns: stamp not increasing")
            return
        if not self.world_frame:
            self.world_frame = pose.frame_id.lstrip("/") or "world"
        if pose.child_frame_id:  # a pose without child frame is resolved at the first image
            self._resolve_extrinsic_once(pose.child_frame_id)
        self.drain(final=False)

    def on_image(self, raw: RawMessage) -> None:
        self.summary.images_total += 1
        try:
            msg = self.log.decode(raw)
            stamp = adapters.stamp_ns(msg)
        except RatkfError as err:  # one undecodable message is counted, not fatal
            self.summary.skip("bad_image", str(err))
            return
        except (AttributeError, TypeError) as err:  # a message without a usable stamp
            self.summary.skip("bad_image", f"{raw.topic} at {raw.log_time_ns} ns: {err}")
            return
        if self.camera is None and self.intrinsics is not None:
            # --intrinsics: the camera frame is the image's own frame
            self.camera = dataclasses.replace(self.intrinsics, frame_id=adapters.frame_id(msg))
        self.pending.append(_PendingImage(raw.topic, stamp, msg))
        while len(self.pending) > MAX_PENDING_IMAGES:
            old = self.pending.popleft()
            self.summary.skip("after_pose_range", f"{old.topic} at {old.stamp_ns} ns: no pose")
        self.drain(final=False)

    # -- synchronisation ------------------------------------------------------------------
    def _resolve_extrinsic_once(self, child_frame: str) -> None:
        if self.extrinsic is not None or self.camera is None:
            return
        camera_frame = self.camera.frame_id.lstrip("/")
        if not child_frame:
            root = self.tf.root_of(camera_frame)
            self.body_frame = root
            if root != camera_frame:
                self.extrinsic = self.tf.lookup(root, camera_frame)
                self.summary.warnings.append(
                    f"pose source names no child frame: poses are taken as {root!r}, the "
                    f"root of the /tf_static tree holding the camera frame {camera_frame!r} "
                    "(pass --extrinsics to set the camera mount)"
                )
                return
            self.extrinsic = RigidTransform.identity()
            self.summary.warnings.append(
                "pose source names no child frame: poses are taken as the camera optical "
                "frame (pass --extrinsics to set the camera mount)"
            )
            return
        try:
            self.extrinsic = self.tf.lookup(child_frame, camera_frame)
        except SyncError as err:
            self.extrinsic_problem = str(err)  # reported with each image it costs

    def drain(self, final: bool) -> None:
        """Process the pending images whose pose bracket is complete (all of them if final)."""
        latest = self.poses.latest_ns
        if self.camera is None and not final:
            return  # CameraInfo often follows its first image: wait for it (bounded queue)
        if self.tracker is None and self.camera is not None and not self._make_tracker(final):
            return  # auto: the frame rate is known from two images
        while self.pending:
            image = self.pending[0]
            if not final and (latest is None or image.stamp_ns > latest):
                return
            self.pending.popleft()
            self.process_image(image)

    def _make_tracker(self, final: bool) -> bool:
        """Make the tracker of ``--tracker`` (``auto``: from the interval between the
        first two pending images; wait for them unless ``final``); whether it is made."""
        assert self.camera is not None
        params = self.config.tracker
        interval = None
        if params.kind == "auto":
            stamps = sorted({image.stamp_ns for image in self.pending})
            if len(stamps) < 2 and not final:
                return False
            interval = (stamps[1] - stamps[0]) * 1e-9 if len(stamps) >= 2 else None
        kind, reason = choose_tracker(params.kind, interval)
        self.tracker = make_tracker(self.camera, dataclasses.replace(params, kind=kind))
        self.summary.tracker, self.summary.tracker_reason = kind, reason
        return True

    def process_image(self, image: _PendingImage) -> None:
        msg, stamp = image.msg, image.stamp_ns
        where = f"{image.topic} at {stamp} ns"
        if self.camera is None or self.tracker is None:
            self.summary.skip("before_camera_info", f"{where}: no CameraInfo yet")
            return
        if self.last_image_ns is not None and stamp <= self.last_image_ns:
            reason = "image_duplicate" if stamp == self.last_image_ns else "image_out_of_order"
            self.summary.skip(reason, f"{where}: stamp not after {self.last_image_ns} ns")
            return
        lookup = self.poses.lookup(stamp)
        if lookup.status is not LookupStatus.OK or lookup.transform is None:
            self.summary.skip(lookup.status.value, f"{where}: no pose to interpolate")
            return
        if self.extrinsic is None:
            self._resolve_extrinsic_once(self.poses.child_frame_id)
            if self.extrinsic is None:
                self.summary.skip("no_extrinsic", f"{where}: {self.extrinsic_problem}")
                return
        self.last_image_ns = stamp
        self.poses.trim_before(stamp)
        base = lookup.transform
        cam = base @ self.extrinsic
        camera_frame = self.camera.frame_id.lstrip("/") or "camera"
        body_frame = self.poses.child_frame_id or self.body_frame
        tf = self.tf_out.plan(self.world_frame, camera_frame, body_frame, base, cam)
        covariance = self.pose_cov if self.pose_cov is not None else lookup.covariance
        if covariance is None:  # a /tf frame pair carries no covariance
            topic = self.summary.topics.pose_topic if self.summary.topics else "/tf"
            self._default_pose_noise(topic, "tf2_msgs/msg/TFMessage")
            covariance = self.default_pose_cov
        pose = CameraPose(
            stamp_ns=stamp,
            rotation_wc=cam.matrix,
            center_w=cam.translation.copy(),
            covariance=covariance,
            pivot_w=base.translation.copy(),
        )
        gray = self.decoding.submit(_decode_gray, self.camera, msg)
        tracks = self.tracking.submit(_track, self.tracker, gray, pose)
        self.in_flight.append(_InFlight(image.topic, where, pose, self.camera, tracks, tf))
        while len(self.in_flight) > TRACK_AHEAD:
            self.estimate(self.in_flight.popleft())

    def _default_pose_noise(self, topic: str, msgtype: str) -> None:
        """Warn once that the pose source has no covariance and the default is used."""
        if self.default_pose_noise_used:
            return
        self.default_pose_noise_used = True
        pos, rot = DEFAULT_POSE_SIGMA
        what = "an all-zero covariance" if msgtype.endswith("Odometry") else "no covariance"
        source = f"{topic} {':'.join(self.config.pose_tf)}" if self.config.pose_tf else topic
        self.summary.warnings.append(
            f"pose source {source} ({msgtype}) has {what}: assumed pose noise {pos:g} m and "
            f'{rot:g} deg (1 sigma per axis); set it with --pose-sigma "POS_M ROT_DEG"'
        )

    # -- estimation -----------------------------------------------------------------------
    def estimate(self, image: _InFlight) -> None:
        """Run every filter on one tracked image and queue its output (images in order)."""
        try:
            tracks = image.tracks.result()
        except adapters.MessageError as err:  # undecodable, or not the CameraInfo's size
            self.summary.skip(err.reason, f"{image.where}: {err}")
            return
        pose, camera, image_topic = image.pose, image.camera, image.topic
        if self.on_tracks is not None:
            self.on_tracks(pose, tracks)
        K = camera.K
        self.summary.images_processed += 1
        every = self.config.map_every
        map_due = every is not None and self.summary.images_processed % every == 0
        display_due = _display_due(self.summary.images_processed)
        # the same sightings go to every method
        old = ~tracks.is_new
        old_ids, old_px = tracks.ids[old], tracks.undistorted_px[old]
        new = tracks.is_new
        new_ids, new_px, new_raw = tracks.ids[new], tracks.undistorted_px[new], tracks.raw_px[new]
        frames = []
        self.track_stats.add(tracks.ids)
        focal_px = 0.5 * float(K[0, 0] + K[1, 1])
        snapshots: list[MapSnapshot | None] = []
        displays: list[MapSnapshot | None] = []
        draw = ellipsoids_due(pose.stamp_ns, self.ellipsoids_ns)
        if draw:
            self.ellipsoids_ns = pose.stamp_ns
        for bank, publication in zip(self.banks, self.publications, strict=True):
            retired = bank.retire(tracks.lost_ids)  # final: out of the bank, onto disk
            publication.retire(retired)
            batch = bank.update(old_ids, old_px, K, pose)
            self.health_stats[bank.method].add(batch, pose, focal_px)
            n_new = bank.initialize(new_ids, new_px, new_raw, K, pose)
            applied = batch.r > 0.0  # gated or too close to the camera: not applied
            changed = np.concatenate([batch.landmark_ids[applied], new_ids])
            if len(retired):  # batch solves a track as it retires: on /retired, not here
                changed = changed[~np.isin(changed, retired.ids)]
            counts = bank.frame_counts(batch, tracked=len(tracks), initialized=n_new)
            totals = self.summary.methods[bank.method]
            totals.updates += int(applied.sum())
            totals.corrected += int(((batch.flags & FLAG_CORRECTED) != 0).sum())
            totals.rejected += int((~applied).sum())
            totals.r_sum += float(batch.r[applied].sum())
            active = bank.table() if map_due or draw or display_due else None
            snapshot = publication.snapshot(active) if active is not None else None
            snapshots.append(snapshot if map_due else None)
            displays.append(snapshot if display_due else None)
            frames.append(
                MethodFrame(
                    method=bank.method,
                    updated=bank.table(np.sort(changed)),
                    batch=batch,
                    counts=counts,
                    map=None,
                    retired=retired,
                    cloud=retired,
                    ellipsoids=active if draw else None,
                )
            )
        frame = FrameOutput(
            stamp_ns=pose.stamp_ns,
            world_frame=self.world_frame,
            camera_frame=camera.frame_id.lstrip("/") or "camera",
            image_topic=image_topic,
            pose=pose,
            tracks=TrackOverlay(
                ids=tracks.ids,
                raw_px=tracks.raw_px,
                tails_px=tracks.tails_px,
                is_new=tracks.is_new,
            ),
            methods=frames,
            skipped=dict(self.summary.skipped),
            tf=image.tf,
        )
        self._hold(frame, snapshots, displays)

    def _hold(
        self,
        frame: FrameOutput,
        snapshots: list[MapSnapshot | None],
        displays: list[MapSnapshot | None],
    ) -> None:
        """Write frames one behind, so the last one can carry the final map."""
        if self.held is not None:
            self._write_held()
        self.held, self.held_snapshots, self.held_displays = frame, snapshots, displays

    def _write_held(self) -> None:
        """Write the held frame and the map snapshots due with it."""
        held = self.held
        assert held is not None
        self.writer.write_frame(held)
        for mf, publication, snapshot in zip(
            held.methods, self.publications, self.held_snapshots, strict=True
        ):
            if snapshot is not None:
                for part in publication.map_parts(snapshot):
                    self.writer.write_map(held.stamp_ns, held.world_frame, mf.method, part)
        for mf, publication, display in zip(
            held.methods, self.publications, self.held_displays, strict=True
        ):
            if display is not None:
                parts = publication.map_parts(display)
                centre = held.pose.center_w
                self.writer.write_map_cloud(
                    held.stamp_ns, held.world_frame, mf.method, parts, centre
                )

    def stop_tracking(self) -> None:
        """End the decoding and tracking threads (a running image is waited for) and
        delete the spools of retired landmarks."""
        self.decoding.shutdown(wait=True, cancel_futures=True)
        self.tracking.shutdown(wait=True, cancel_futures=True)
        for publication in self.publications:
            publication.close()

    def finish(self) -> None:
        self.drain(final=True)
        while self.in_flight:
            self.estimate(self.in_flight.popleft())
        for bank in self.banks:
            totals = self.summary.methods[bank.method]
            totals.landmarks = bank.created_total
            totals.diverged = bank.diverged_total
        self.judge_health()
        if self.held is not None:
            # the last image: its cloud adds the landmarks still tracked (so the clouds of
            # the run hold the final map once), and the final map follows in parts
            methods = []
            finals: list[MapSnapshot | None] = []
            for mf, bank, publication in zip(
                self.held.methods, self.banks, self.publications, strict=True
            ):
                active = bank.final_table()
                parts = [t for t in (mf.retired, active) if t is not None and len(t)]
                cloud = concat_tables(parts) if parts else mf.cloud
                methods.append(dataclasses.replace(mf, cloud=cloud, ellipsoids=active))
                finals.append(publication.snapshot(active))
            health = {m: s.health for m, s in self.summary.methods.items()}
            self.held = dataclasses.replace(self.held, methods=methods, health=health)
            self.held_snapshots = self.held_displays = finals
            self._write_held()
            self.held = None
        self.summary.warnings.extend(self.tf_out.conflicts)
        if self.tf_out.problem is not None:
            self.summary.warnings.append(f"output /tf: {self.tf_out.problem}")

    def judge_health(self) -> None:
        """Give every method its health verdict (the run's figures, no truth)."""
        summary = self.summary
        image_skips = {r: n for r, n in summary.skipped.items() if r in IMAGE_SKIP_REASONS}
        facts = RunFacts(
            images_total=summary.images_total,
            images_processed=summary.images_processed,
            image_skips=image_skips,
            track_length_median=self.track_stats.median_length(),
            pixel_sigma_px=self.config.filter.pixel_sigma_px,
        )
        for method, totals in summary.methods.items():
            stats = self.health_stats[method]
            totals.health = judge(stats.facts(totals.landmarks, totals.diverged), facts)

    # -- copying --------------------------------------------------------------------------
    def copy_records(self) -> None:
        """Copy the input's MCAP metadata records and attachments as stored."""
        for record in self.log.metadata_records():
            if record.name == METADATA_NAME:
                # an earlier ratkf output as input: a second record would clash with this
                # run's own (readers take the "ratkf" record as this run's configuration)
                self.summary.skip(
                    "not_copied_ratkf_metadata",
                    f"metadata record {record.name!r}: input holds ratkf output",
                )
                continue
            self.writer.copy_metadata(record.name, record.metadata)
            self.summary.metadata_copied += 1
        for attachment in self.log.attachments():
            self.writer.copy_attachment(
                attachment.name,
                attachment.media_type,
                attachment.data,
                attachment.log_time_ns,
                attachment.create_time_ns,
            )
            self.summary.attachments_copied += 1

    def copy(self, raw: RawMessage) -> None:
        if is_output_topic(raw.topic):
            # an earlier ratkf output as input: its results would mix with this run's
            self.summary.skip("not_copied_ratkf_topic", f"{raw.topic}: input holds ratkf output")
            return
        if raw.serialization not in ("cdr", "ros1"):
            # protobuf/JSON channels have no CDR form; the output stays a pure ROS 2 MCAP
            self.summary.skip(
                f"not_copied_{raw.serialization or 'unknown'}",
                f"{raw.topic}: {raw.msgtype or 'schemaless'} messages are "
                f"{raw.serialization or 'of no encoding'}, not ROS (use ratkf convert to "
                "keep them)",
            )
            return
        schema = self.schemas.get(raw.msgtype)
        if schema is None:
            schema = self.schemas[raw.msgtype] = self.log.schema_text(raw.msgtype)
        self.writer.copy_message(
            raw.topic, raw.msgtype, schema, self.log.to_cdr(raw), raw.log_time_ns
        )
        self.summary.messages_copied += 1


def _display_due(images: int) -> bool:
    """Whether the ``images``-th image gets a ``/ratkf/<m>/map_cloud`` of every landmark so
    far: images 1, 2, 4, 8, … (and the last, see ``finish``). Those clouds together hold
    about twice the final map (plus the first image's tracks once per doubling), and a
    viewer that seeks to any time finds the map of at least the first half of the log up
    to there."""
    return images > 0 and images & (images - 1) == 0


def _decode_gray(camera: CameraModel, msg: Any) -> NDArray[np.uint8]:
    """Decode one image to grey (runs on the decoding thread).

    Raises:
        adapters.MessageError: the image does not decode, or its size is not the
            CameraInfo's.
    """
    gray = adapters.gray_from_image(msg, (camera.width, camera.height))
    if gray.shape != (camera.height, camera.width):
        raise adapters.MessageError(
            "image_size_mismatch",
            f"image {gray.shape[1]}x{gray.shape[0]} but CameraInfo {camera.width}x{camera.height}",
        )
    return gray


def _track(tracker: Tracker, gray: Future[NDArray[np.uint8]], pose: CameraPose) -> TrackFrame:
    """Track one decoded image (runs on the tracking thread, images in order); the pose
    gates descriptor matches.

    Raises:
        adapters.MessageError: the image's decoding failed (the tracker is not touched).
    """
    return tracker.track(gray.result(), pose)


@dataclass(frozen=True, slots=True, eq=False)
class _InFlight:
    """An image handed to the tracking thread, with what its estimation step needs."""

    topic: str
    where: str
    pose: CameraPose
    camera: CameraModel
    tracks: Future[TrackFrame]
    tf: list[StaticTransform]


@dataclass(frozen=True, slots=True)
class _PendingImage:
    """An image waiting for the pose after its stamp (decoded message, not yet converted)."""

    topic: str
    stamp_ns: int
    msg: Any


def run(
    config: RunConfig,
    progress: ProgressCallback | None = None,
    on_tracks: TracksCallback | None = None,
) -> RunSummary:
    """Run the whole job: read ``config.input_path``, write ``config.output_path``.

    Args:
        config: the run configuration.
        progress: called after each message with the log time covered and the total, ns.
        on_tracks: called with the pose and tracks of each processed image, in order.

    Returns:
        The run summary (counts per method, skipped messages per reason).

    Raises:
        LogReadError: unreadable or corrupt log; MissingInputError: no images, poses or
        CameraInfo; LogWriteError: output cannot be written; SyncError: no usable image.
        The output path is never left half-written.
    """
    started = time.perf_counter()
    summary = RunSummary(str(config.input_path), str(config.output_path))
    with open_log(config.input_path, config.on_corrupt) as log:
        for loss in log.losses:
            summary.skip(loss.reason, loss.detail)
        topics = select_topics(
            log.topics(),
            str(config.input_path),
            config.camera_topic,
            config.pose_topic,
            need_camera_info=config.intrinsics_path is None,
            pose_tf=config.pose_tf,
        )
        summary.topics = topics
        summary.warnings.extend(log.warnings)
        intrinsics = (
            load_intrinsics(config.intrinsics_path, topics.image_topic)
            if config.intrinsics_path is not None
            else None
        )
        metadata = {
            "ratkf_version": __version__,
            "input": str(config.input_path),
            "config": json.dumps(config.to_metadata(), sort_keys=True),
            PROVENANCE_KEY: json.dumps(provenance(config), sort_keys=True),
        }
        with OutputWriter(config.output_path, metadata=metadata, force=config.force) as writer:
            state = _Run(config, log, writer, summary)
            state.intrinsics = intrinsics
            state.on_tracks = on_tracks
            try:
                handlers = {
                    topics.image_topic: state.on_image,
                    topics.pose_topic: state.on_tf_dynamic if topics.pose_tf else state.on_pose,
                    **{t: state.on_tf_static for t in topics.tf_static_topics},
                }
                if topics.camera_info_topic is not None:
                    handlers[topics.camera_info_topic] = state.on_camera_info
                if config.copy_input:  # their links are part of the output's tf tree
                    for t in dynamic_tf_topics(log.topics()):
                        handlers.setdefault(t.topic, state.on_tf_copied)
                start, total = log.start_ns, max(1, log.end_ns - log.start_ns)
                wanted = None if config.copy_input else topics.all_topics
                if config.copy_input:
                    state.copy_records()
                for raw in log.messages(wanted):
                    if config.copy_input:
                        state.copy(raw)
                    handler = handlers.get(raw.topic)
                    if handler is not None:
                        handler(raw)
                    if progress is not None:
                        progress(raw.log_time_ns - start, total)
                state.finish()
            finally:
                state.stop_tracking()
            if summary.images_processed == 0:
                raise _nothing_processed(config, summary)
    summary.elapsed_s = time.perf_counter() - started
    return summary


def _nothing_processed(config: RunConfig, summary: RunSummary) -> Exception:
    """The error for a run in which no image could be used: the most common skip reason
    with its first occurrence, then the other reasons (often the cause: an undecodable
    ``/tf_static`` leaves every image without its camera mount)."""
    path = config.input_path
    if summary.images_total == 0:
        return MissingInputError(f"{path}: no image messages on the camera topic")
    ranked = summary.skipped.most_common() or [("unknown", 0)]
    (reason, count), others = ranked[0], ranked[1:]
    detail = summary.first_skip.get(reason, "")
    message = f"{path}: no image could be used ({count} skipped as {reason}: {detail})"
    if others:
        listed = ", ".join(f"{n} {r}" for r, n in others)
        first, _ = others[0]
        message += f"; also skipped: {listed} (first {first}: {summary.first_skip.get(first, '')})"
    return SyncError(message)
