"""The frozen configuration of one ``ratkf run``."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import ConfigError
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.tracking.klt import TrackerParams

__all__ = [
    "DEFAULT_POSE_SIGMA",
    "RunConfig",
    "parse_extrinsics",
    "parse_pose_sigma",
    "parse_pose_tf",
    "pose_sigma_covariance",
]

#: Pose noise ``(position m, rotation deg)`` (1σ per axis) assumed for a pose source that
#: carries no covariance (PoseStamped, TransformStamped, a /tf frame pair, PoseInFrame, an
#: Odometry whose covariance is all zeros). Taken as perfect, such poses make the NIS gate
#: reject good observations. 1 cm and 0.2° is what such sources deliver between the images
#: a feature is tracked over (a few seconds): visual-inertial odometry drifts about 1 % of
#: the distance and a few tenths of a degree; motion capture is better than 1 mm and
#: 0.1°, but its few milliseconds of camera synchronisation error at 1 rad/s add 0.1-0.3°;
#: wheel odometry is worse on rotation (pass ``--pose-sigma "0.03 1"`` there). README,
#: "Pose noise of sources without covariance".
DEFAULT_POSE_SIGMA: tuple[float, float] = (0.01, 0.2)


def pose_sigma_covariance(sigma: tuple[float, float]) -> NDArray[np.float64]:
    """``(position m, rotation deg)`` std devs as a ``(6, 6)`` diagonal covariance (m², rad²)."""
    pos, rot = sigma[0], math.radians(sigma[1])
    return np.diag([pos * pos] * 3 + [rot * rot] * 3)


#: ``--max-features`` at and below which the tracker keeps its default corner spacing.
DEFAULT_FEATURE_BUDGET = 300


def tracker_for_budget(max_features: int, kind: str = "auto") -> TrackerParams:
    """Tracker settings for a ``--max-features`` budget (the detection policy, issue 25).

    Each track keeps new corners out of the ``3 d × 3 d`` pixel block around it (``d`` =
    ``min_distance_px``, 10 px by default), which caps a VGA image at about a thousand
    tracks whatever the budget. Above :data:`DEFAULT_FEATURE_BUDGET` the spacing shrinks
    with the budget so the same area can hold it: ``d = 10 √(300 / N)`` px, at least 3 px
    (``N`` = 1000: 5 px; 2000: 4 px). At or below 300 the defaults are unchanged.
    """
    base = TrackerParams(max_features=max_features, kind=kind)
    if max_features <= DEFAULT_FEATURE_BUDGET:
        return base
    spacing = base.min_distance_px * math.sqrt(DEFAULT_FEATURE_BUDGET / max_features)
    return dataclasses.replace(base, min_distance_px=max(3, round(spacing)))


def parse_pose_sigma(text: str) -> tuple[float, float]:
    """Parse ``"POS_M ROT_DEG"`` (position std dev in metres, rotation std dev in degrees).

    Raises:
        ConfigError: not 2 finite numbers >= 0.
    """
    parts = text.replace(",", " ").split()
    try:
        values = tuple(float(p) for p in parts)
    except ValueError as err:
        raise ConfigError(f"--pose-sigma must be 2 numbers 'POS_M ROT_DEG', got {text!r}") from err
    if len(values) != 2 or not all(math.isfinite(v) and v >= 0 for v in values):
        raise ConfigError(
            f"--pose-sigma must be 2 finite numbers >= 0 'POS_M ROT_DEG', got {text!r}"
        )
    return values[0], values[1]


def parse_pose_tf(text: str) -> tuple[str, str]:
    """Parse ``"PARENT:CHILD"`` (two tf frame ids, e.g. ``odom:base_link``).

    Raises:
        ConfigError: not two non-empty, different frame ids.
    """
    parent, sep, child = text.partition(":")
    parent, child = parent.strip().lstrip("/"), child.strip().lstrip("/")
    if not sep or not parent or not child or parent == child:
        raise ConfigError(f"--pose-tf must be 'PARENT:CHILD' (e.g. odom:base_link), got {text!r}")
    return parent, child


def parse_extrinsics(text: str) -> tuple[float, ...]:
    """Parse ``"x y z qx qy qz qw"`` (metres, unit quaternion) into 7 floats.

    Raises:
        ConfigError: not 7 finite numbers, or a zero quaternion.
    """
    parts = text.replace(",", " ").split()
    try:
        values = tuple(float(p) for p in parts)
    except ValueError as err:
        raise ConfigError(
            f"--extrinsics must be 7 numbers 'x y z qx qy qz qw', got {text!r}"
        ) from err
    if len(values) != 7 or not all(math.isfinite(v) for v in values):
        raise ConfigError(
            f"--extrinsics must be 7 finite numbers 'x y z qx qy qz qw', got {text!r}"
        )
    if math.sqrt(sum(v * v for v in values[3:])) < 1e-9:
        raise ConfigError(f"--extrinsics has a zero quaternion: {text!r}")
    return values


@dataclass(frozen=True, slots=True)
class RunConfig:
    """Everything one run needs; built by the CLI from flags and ``--config``.

    Attributes:
        input_path: the log to read.
        output_path: the MCAP to write.
        methods: filter methods to run side by side.
        filter: filter parameters shared by every method.
        tracker: tracker parameters.
        camera_topic: image topic, or ``None`` to auto-detect.
        pose_topic: pose topic, or ``None`` to auto-detect.
        extrinsics: ``(x, y, z, qx, qy, qz, qw)`` pose-child ``<-`` camera optical frame,
            or ``None`` to use ``/tf_static``.
        map_every: also write a snapshot of every landmark so far every this many processed
            images, or ``None`` (default) for the final map after the last image only.
        copy_input: copy every input topic, MCAP metadata record and attachment into the
            output.
        force: overwrite an existing output.
        max_pose_gap_s: largest gap between poses to interpolate across, seconds.
        pose_sigma: ``(position m, rotation deg)`` std devs replacing the pose source's
            covariance (diagonal), or ``None`` to use the source's own.
        pose_tf: ``(parent, child)`` frames on dynamic ``/tf`` as the pose source, or
            ``None`` for a pose topic.
        intrinsics_path: ROS camera_calibration or Kalibr camchain YAML giving the camera
            model (CameraInfo is then not needed), or ``None``.
        on_corrupt: ``stop`` (a damaged log is an error) or ``skip`` (read what is
            readable of a damaged MCAP and count what was lost).
        hash_input: also record a SHA-256 of the input's bytes in the output's provenance
            (``ratkf batch --check-content``); reads the input once more.
    """

    input_path: Path
    output_path: Path
    methods: tuple[str, ...] = ("rational",)
    filter: FilterParams = field(default_factory=FilterParams)
    tracker: TrackerParams = field(default_factory=TrackerParams)
    camera_topic: str | None = None
    pose_topic: str | None = None
    extrinsics: tuple[float, ...] | None = None
    map_every: int | None = None
    copy_input: bool = True
    force: bool = False
    max_pose_gap_s: float = 0.5
    pose_sigma: tuple[float, float] | None = None
    pose_tf: tuple[str, str] | None = None
    intrinsics_path: Path | None = None
    on_corrupt: str = "stop"
    hash_input: bool = False

    def __post_init__(self) -> None:
        if self.on_corrupt not in ("stop", "skip"):
            raise ConfigError(f"--on-corrupt must be stop or skip, got {self.on_corrupt!r}")
        if not self.methods:
            raise ConfigError("at least one --method is needed")
        if len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"--method given twice: {list(self.methods)!r}")
        if self.map_every is not None and self.map_every < 1:
            raise ConfigError(f"--map-every must be at least 1, got {self.map_every!r}")
        if not (math.isfinite(self.max_pose_gap_s) and self.max_pose_gap_s > 0):
            raise ConfigError(f"--max-pose-gap must be > 0 seconds, got {self.max_pose_gap_s!r}")
        if self.extrinsics is not None and len(self.extrinsics) != 7:
            raise ConfigError(f"extrinsics must have 7 values, got {self.extrinsics!r}")
        if self.output_path.resolve() == self.input_path.resolve():
            raise ConfigError(f"{self.output_path}: output would overwrite the input log")

    @property
    def extrinsic_transform(self) -> RigidTransform | None:
        """``--extrinsics`` as a transform pose-child ``<-`` camera, or ``None``."""
        if self.extrinsics is None:
            return None
        e = np.asarray(self.extrinsics, dtype=np.float64)
        return RigidTransform.from_xyz_quat(e[:3], e[3:] / np.linalg.norm(e[3:]))

    def to_metadata(self) -> dict[str, Any]:
        """A JSON-ready description of the configuration (paths as strings)."""
        d = asdict(self)
        d["input_path"] = str(self.input_path)
        d["output_path"] = str(self.output_path)
        if self.intrinsics_path is not None:
            d["intrinsics_path"] = str(self.intrinsics_path)
        return d

    @property
    def pose_sigma_covariance(self) -> NDArray[np.float64] | None:
        """``--pose-sigma`` as a ``(6, 6)`` diagonal covariance (m², rad²), or ``None``."""
        if self.pose_sigma is None:
            return None
        return pose_sigma_covariance(self.pose_sigma)
