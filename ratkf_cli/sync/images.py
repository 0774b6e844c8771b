"""Images matched to their camera poses as the log streams in log-time order.

:class:`ImageSync` takes the CameraInfo, pose, ``/tf`` and image messages of a run. An
image waits in a short queue until a pose after its stamp has arrived (or the log ends);
then it gets its camera pose (the pose source at its stamp, see
:class:`~ratkf_cli.sync.poses.PoseBuffer`, times the camera mount from ``/tf_static`` or
``--extrinsics``) and the ``/tf`` links the output adds for it, and goes to the run as a
:class:`SyncedImage`, in stamp order. A message that cannot be used is a counted skip in
the run summary.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ratkf_cli.config import DEFAULT_POSE_SIGMA, RunConfig, pose_sigma_covariance
from ratkf_cli.errors import LogReadError, RatkfError, SyncError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.logio import adapters
from ratkf_cli.logio.odometry_cdr import ODOMETRY, odometry_pose_fields
from ratkf_cli.logio.reader import Log
from ratkf_cli.logio.records import PoseSample, RawMessage, StaticTransform
from ratkf_cli.skips import SkipReason
from ratkf_cli.summary import RunSummary
from ratkf_cli.sync.poses import LookupStatus, PoseBuffer
from ratkf_cli.sync.tf_chain import TfChainPoses
from ratkf_cli.sync.tf_output import OutputTfPlanner
from ratkf_cli.sync.tf_tree import StaticTfTree

__all__ = ["MAX_PENDING_IMAGES", "ImageSync", "PendingImage", "SyncedImage"]

#: Images waiting for a later pose; older ones are dropped as ``after_pose_range``.
MAX_PENDING_IMAGES = 256


@dataclass(frozen=True, slots=True)
class PendingImage:
    """An image waiting for the pose after its stamp (decoded message, not yet converted)."""

    topic: str
    stamp_ns: int
    msg: Any


@dataclass(frozen=True, slots=True, eq=False)
class SyncedImage:
    """An image with its camera pose, ready to be decoded, tracked and estimated.

    ``where`` names the image in skip details (``"<topic> at <stamp> ns"``); ``tf`` holds
    the ``/tf`` links the output adds at its stamp.
    """

    topic: str
    where: str
    msg: Any
    pose: CameraPose
    camera: CameraModel
    tf: list[StaticTransform]


class ImageSync:
    """The synchronisation state of one run: CameraInfo, poses, ``/tf`` and waiting images.

    Args:
        config: the run configuration (pose source, ``--max-pose-gap``, ``--pose-sigma``,
            ``--extrinsics``, ``--copy-input``).
        log: the open input log (decodes the messages).
        summary: the run summary that counts skips and collects warnings.
        intrinsics: the camera of ``--intrinsics`` (``None``: from CameraInfo).
        ready: ``ready(final)``: whether the run can take images now (it makes its
            tracker, which may wait for a second image); called with the camera known.
        take: called with each synchronised image, in stamp order.
    """

    def __init__(
        self,
        config: RunConfig,
        log: Log,
        summary: RunSummary,
        intrinsics: CameraModel | None,
        ready: Callable[[bool], bool],
        take: Callable[[SyncedImage], None],
    ) -> None:
        self.config = config
        self.log = log
        self.summary = summary
        self.ready = ready
        self.take = take
        self.camera: CameraModel | None = None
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
        self.intrinsics = intrinsics
        self.extrinsic: RigidTransform | None = config.extrinsic_transform
        self.extrinsic_problem = "no /tf_static chain to the camera frame yet"
        self.world_frame = ""
        self.body_frame = ""  # the pose's frame when the pose source names no child frame
        self.tf_out = OutputTfPlanner(self.tf, config.copy_input)
        self.pending: deque[PendingImage] = deque()
        self.last_image_ns: int | None = None

    # -- input messages -------------------------------------------------------------------
    def _decode(self, raw: RawMessage) -> Any:
        """The decoded message; bytes that do not decode are one bad message, a
        :class:`~ratkf_cli.logio.adapters.MessageError` (``undecodable``) to count."""
        try:
            return self.log.decode(raw)
        except LogReadError as err:
            raise adapters.MessageError(SkipReason.UNDECODABLE, str(err)) from err

    def on_camera_info(self, raw: RawMessage) -> None:
        """The first usable CameraInfo gives the camera model (later ones are ignored)."""
        if self.camera is not None:
            return
        try:
            self.camera = adapters.camera_model_from_info(self._decode(raw))
        except adapters.MessageError as err:
            self.summary.skip(err.reason, f"{raw.topic} at {raw.log_time_ns} ns: {err}")
            return
        self.drain(final=False)

    def on_tf_static(self, raw: RawMessage) -> None:
        """A ``/tf_static`` message: its links join the static tree (the camera mount)."""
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
            return  # not copied (see ratkf_cli.input_copy.InputCopier.copy)
        try:
            for link in adapters.transforms_from_tf(self._decode(raw)):
                self.tf_out.add_dynamic(link.parent, link.child)
        except adapters.MessageError as err:
            self.summary.skip(err.reason, f"{raw.topic} at {raw.log_time_ns} ns: {err}")

    def on_pose(self, raw: RawMessage) -> None:
        """A message of the pose topic (odometry or a pose type with a stamp)."""
        try:
            pose = self._pose_sample(raw)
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

    def _pose_sample(self, raw: RawMessage) -> PoseSample:
        """The pose of a pose-topic message; a ROS 2 Odometry read straight from its bytes
        (:mod:`~ratkf_cli.logio.odometry_cdr`: the same pose, without rosbags' objects).

        Raises:
            adapters.MessageError: the message is not a usable pose, or does not decode.
        """
        if raw.msgtype == ODOMETRY and raw.serialization == "cdr":
            fields = odometry_pose_fields(raw.data)
            if fields is not None:
                return adapters.pose_sample(*fields)
        return adapters.pose_from_message(self._decode(raw))

    def on_image(self, raw: RawMessage) -> None:
        """An image message: queued until a pose after its stamp has arrived."""
        self.summary.images_total += 1
        try:
            msg = self.log.decode(raw)
            stamp = adapters.stamp_ns(msg)
        except RatkfError as err:  # one undecodable message is counted, not fatal
            self.summary.skip(SkipReason.BAD_IMAGE, str(err))
            return
        except (AttributeError, TypeError) as err:  # a message without a usable stamp
            self.summary.skip(SkipReason.BAD_IMAGE, f"{raw.topic} at {raw.log_time_ns} ns: {err}")
            return
        if self.camera is None and self.intrinsics is not None:
            # --intrinsics: the camera frame is the image's own frame
            self.camera = dataclasses.replace(self.intrinsics, frame_id=adapters.frame_id(msg))
        self.pending.append(PendingImage(raw.topic, stamp, msg))
        while len(self.pending) > MAX_PENDING_IMAGES:
            old = self.pending.popleft()
            self.summary.skip(
                SkipReason.AFTER_POSE_RANGE, f"{old.topic} at {old.stamp_ns} ns: no pose"
            )
        self.drain(final=False)

    # -- synchronisation ------------------------------------------------------------------
    def _resolve_extrinsic_once(self, child_frame: str) -> None:
        """Find the camera mount from the pose's child frame (once; a failure is kept
        in ``extrinsic_problem`` and reported with each image it costs)."""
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
        """Synchronise the pending images whose pose bracket is complete (all of them if
        final) and hand them on in order."""
        latest = self.poses.latest_ns
        if self.camera is None and not final:
            return  # CameraInfo often follows its first image: wait for it (bounded queue)
        if self.camera is not None and not self.ready(final):
            return  # the tracker of --tracker auto: the frame rate is known from two images
        while self.pending:
            image = self.pending[0]
            if not final and (latest is None or image.stamp_ns > latest):
                return
            self.pending.popleft()
            self._synchronise(image)

    def _synchronise(self, image: PendingImage) -> None:
        """Give one image its camera pose and hand it on (or count why it is skipped)."""
        msg, stamp = image.msg, image.stamp_ns
        where = f"{image.topic} at {stamp} ns"
        if self.camera is None:
            self.summary.skip(SkipReason.BEFORE_CAMERA_INFO, f"{where}: no CameraInfo yet")
            return
        if self.last_image_ns is not None and stamp <= self.last_image_ns:
            reason = (
                SkipReason.IMAGE_DUPLICATE
                if stamp == self.last_image_ns
                else SkipReason.IMAGE_OUT_OF_ORDER
            )
            self.summary.skip(reason, f"{where}: stamp not after {self.last_image_ns} ns")
            return
        lookup = self.poses.lookup(stamp)
        if lookup.status is not LookupStatus.OK or lookup.transform is None:
            self.summary.skip(lookup.status.skip_reason, f"{where}: no pose to interpolate")
            return
        if self.extrinsic is None:
            self._resolve_extrinsic_once(self.poses.child_frame_id)
            if self.extrinsic is None:
                self.summary.skip(SkipReason.NO_EXTRINSIC, f"{where}: {self.extrinsic_problem}")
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
        self.take(SyncedImage(image.topic, where, msg, pose, self.camera, tf))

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

    def warn_output_tf(self) -> None:
        """Add the output ``/tf`` tree's conflicts and problem to the run's warnings (at
        the end of the run)."""
        self.summary.warnings.extend(self.tf_out.conflicts)
        if self.tf_out.problem is not None:
            self.summary.warnings.append(f"output /tf: {self.tf_out.problem}")
