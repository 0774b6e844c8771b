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

Where the parts live: :class:`~ratkf_cli.sync.images.ImageSync` matches images to poses
and hands them to the run in order; this module tracks them ahead, runs the filters
(``_Run.estimate``) and writes the output one image behind; the input is copied by
:class:`~ratkf_cli.input_copy.InputCopier`, the health figures are collected by
:class:`~ratkf_cli.health.collect.RunHealth`, and :class:`~ratkf_cli.summary.RunSummary`
is the result.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli import __version__
from ratkf_cli.config import RunConfig
from ratkf_cli.errors import MissingInputError, SyncError
from ratkf_cli.estimation import LandmarkFilterBank, make_filter
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.health.collect import RunHealth
from ratkf_cli.input_copy import InputCopier
from ratkf_cli.logio import adapters
from ratkf_cli.logio.intrinsics import load_intrinsics
from ratkf_cli.logio.reader import Log, open_log
from ratkf_cli.logio.records import StaticTransform
from ratkf_cli.logio.topics import dynamic_tf_topics, select_topics
from ratkf_cli.output.publication import (
    MapSnapshot,
    MethodPublication,
    concat_tables,
    ellipsoids_due,
)
from ratkf_cli.output.writer import FrameOutput, MethodFrame, OutputWriter, TrackOverlay
from ratkf_cli.provenance import PROVENANCE_KEY, provenance
from ratkf_cli.skips import SkipReason
from ratkf_cli.summary import MethodSummary, RunSummary
from ratkf_cli.sync import ImageSync, SyncedImage
from ratkf_cli.tracking import Tracker, TrackFrame, choose_tracker, make_tracker

__all__ = ["MethodSummary", "ProgressCallback", "RunSummary", "TracksCallback", "run"]

#: ``progress(done_ns, total_ns)``: log time covered so far and the log's duration, ns.
ProgressCallback = Callable[[int, int], None]

#: ``on_tracks(pose, tracks)``: the camera pose and the tracks of each processed image, in
#: image order (the sightings every method was given), e.g. to score them offline.
TracksCallback = Callable[[CameraPose, TrackFrame], None]

#: Images decoded and tracked ahead of the one being estimated and written.
TRACK_AHEAD = 1


class _Run:
    """State of one run (kept out of the public API): the tracker and its threads, the
    filter banks, and the frame held back for the final map."""

    def __init__(
        self,
        config: RunConfig,
        log: Log,
        writer: OutputWriter,
        summary: RunSummary,
        intrinsics: CameraModel | None,
        on_tracks: TracksCallback | None,
    ):
        self.config = config
        self.writer = writer
        self.summary = summary
        self.sync = ImageSync(config, log, summary, intrinsics, self.ready, self.take)
        self.tracker: Tracker | None = None
        self.banks: list[LandmarkFilterBank] = [
            make_filter(m, config.filter) for m in config.methods
        ]
        self.held: FrameOutput | None = None
        self.held_snapshots: list[MapSnapshot | None] = []
        self.held_displays: list[MapSnapshot | None] = []  # for /ratkf/<m>/map_cloud
        self.ellipsoids_ns: int | None = None  # stamp of the latest ellipsoids
        # retired landmarks wait on disk next to the output for the final map
        self.publications = [MethodPublication(config.output_path) for _ in config.methods]
        # decoding and tracking, one image ahead of the filters (see the module docstring)
        self.decoding = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ratkf-decoder")
        self.tracking = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ratkf-tracker")
        self.in_flight: deque[_InFlight] = deque()
        self.on_tracks = on_tracks
        for m in config.methods:
            summary.methods[m] = MethodSummary(m)
        self.health = RunHealth(config.methods)

    # -- tracking -------------------------------------------------------------------------
    def ready(self, final: bool) -> bool:
        """Whether images can be taken: the tracker is made (called by the synchronisation
        once the camera is known)."""
        return self.tracker is not None or self._make_tracker(final)

    def _make_tracker(self, final: bool) -> bool:
        """Make the tracker of ``--tracker`` (``auto``: from the interval between the
        first two pending images; wait for them unless ``final``); whether it is made."""
        camera = self.sync.camera
        assert camera is not None
        params = self.config.tracker
        interval = None
        if params.kind == "auto":
            stamps = sorted({image.stamp_ns for image in self.sync.pending})
            if len(stamps) < 2 and not final:
                return False
            interval = (stamps[1] - stamps[0]) * 1e-9 if len(stamps) >= 2 else None
        kind, reason = choose_tracker(params.kind, interval)
        self.tracker = make_tracker(camera, dataclasses.replace(params, kind=kind))
        self.summary.tracker, self.summary.tracker_reason = kind, reason
        return True

    def take(self, image: SyncedImage) -> None:
        """Hand one synchronised image to the decoding and tracking threads, and estimate
        the images more than :data:`TRACK_AHEAD` behind it."""
        assert self.tracker is not None  # images are taken once ready
        gray = self.decoding.submit(_decode_gray, image.camera, image.msg)
        tracks = self.tracking.submit(_track, self.tracker, gray, image.pose)
        self.in_flight.append(
            _InFlight(image.topic, image.where, image.pose, image.camera, tracks, image.tf)
        )
        while len(self.in_flight) > TRACK_AHEAD:
            self.estimate(self.in_flight.popleft())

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
        old_misfit = None if tracks.misfit is None else tracks.misfit[old]
        new = tracks.is_new
        new_ids, new_px, new_raw = tracks.ids[new], tracks.undistorted_px[new], tracks.raw_px[new]
        frames = []
        self.health.tracks.add(tracks.ids)
        focal_px = 0.5 * float(K[0, 0] + K[1, 1])
        snapshots: list[MapSnapshot | None] = []
        displays: list[MapSnapshot | None] = []
        draw = ellipsoids_due(pose.stamp_ns, self.ellipsoids_ns)
        if draw:
            self.ellipsoids_ns = pose.stamp_ns
        for bank, publication in zip(self.banks, self.publications, strict=True):
            retired = bank.retire(tracks.lost_ids)  # final: out of the bank, onto disk
            publication.retire(retired)
            if old_misfit is not None:  # (ignored unless the bank's params use it)
                bank.add_misfits(old_ids, old_misfit)
            batch = bank.update(old_ids, old_px, K, pose)
            self.health.methods[bank.method].add(batch, pose, focal_px)
            n_new = bank.initialize(new_ids, new_px, new_raw, K, pose)
            applied = batch.r > 0.0  # gated or too close to the camera: not applied
            changed = np.concatenate([batch.landmark_ids[applied], new_ids])
            if len(retired):  # batch solves a track as it retires: on /retired, not here
                gone = np.sort(retired.ids)  # (np.isin: the same rows, several times slower)
                at = np.minimum(gone.searchsorted(changed), len(gone) - 1)
                changed = changed[gone.take(at) != changed]
            counts = bank.frame_counts(batch, tracked=len(tracks), initialized=n_new)
            totals = self.summary.methods[bank.method]
            totals.updates += counts.updated  # the applied ones
            totals.corrected += counts.corrected
            totals.rejected += len(batch.r) - counts.updated
            totals.r_sum += float(np.add.reduce(batch.r[applied]))
            updated, active = bank.frame_tables(np.sort(changed), map_due or draw or display_due)
            snapshot = publication.snapshot(active) if active is not None else None
            snapshots.append(snapshot if map_due else None)
            displays.append(snapshot if display_due else None)
            frames.append(
                MethodFrame(
                    method=bank.method,
                    updated=updated,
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
            world_frame=self.sync.world_frame,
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
        for mf, display in zip(held.methods, self.held_displays, strict=True):
            if display is not None:  # the retired ones: as written on /retired so far
                centre = held.pose.center_w
                self.writer.write_map_cloud(
                    held.stamp_ns, held.world_frame, mf.method, display.active, centre
                )

    def stop_tracking(self) -> None:
        """End the decoding and tracking threads (a running image is waited for) and
        delete the spools of retired landmarks."""
        self.decoding.shutdown(wait=True, cancel_futures=True)
        self.tracking.shutdown(wait=True, cancel_futures=True)
        for publication in self.publications:
            publication.close()

    def finish(self) -> None:
        self.sync.drain(final=True)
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
        self.sync.warn_output_tf()

    def judge_health(self) -> None:
        """Give every method its health verdict (the run's figures, no truth)."""
        summary = self.summary
        verdicts = self.health.verdicts(
            summary.images_total,
            summary.images_processed,
            summary.skipped,
            self.config.filter.pixel_sigma_px,
            {m: (totals.landmarks, totals.diverged) for m, totals in summary.methods.items()},
        )
        for method, totals in summary.methods.items():
            totals.health = verdicts[method]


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
            SkipReason.IMAGE_SIZE_MISMATCH,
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
            state = _Run(config, log, writer, summary, intrinsics, on_tracks)
            sync = state.sync
            copier = InputCopier(log, writer, summary)
            try:
                handlers = {
                    topics.image_topic: sync.on_image,
                    topics.pose_topic: sync.on_tf_dynamic if topics.pose_tf else sync.on_pose,
                    **{t: sync.on_tf_static for t in topics.tf_static_topics},
                }
                if topics.camera_info_topic is not None:
                    handlers[topics.camera_info_topic] = sync.on_camera_info
                if config.copy_input:  # their links are part of the output's tf tree
                    for t in dynamic_tf_topics(log.topics()):
                        handlers.setdefault(t.topic, sync.on_tf_copied)
                start, total = log.start_ns, max(1, log.end_ns - log.start_ns)
                wanted = None if config.copy_input else topics.all_topics
                if config.copy_input:
                    copier.copy_records()
                for raw in log.messages(wanted):
                    if config.copy_input:
                        copier.copy(raw)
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
