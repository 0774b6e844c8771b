"""One call that simulates a scenario and writes the log and its truth file."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ratkf_cli import __version__
from ratkf_cli.errors import ConfigError, LogWriteError
from ratkf_cli.simulate import messages
from ratkf_cli.simulate.render import Renderer
from ratkf_cli.simulate.scenario import BASE_FRAME, WORLD_FRAME, CorridorScenario, Scenario
from ratkf_cli.simulate.truth import (
    TRUTH_SCHEMA,
    TRUTH_SCHEMA_VERSION,
    default_truth_path,
    dumps_truth,
)
from ratkf_cli.simulate.writer import FORMATS, check_target, open_log_writer, write_text_atomically
from ratkf_cli.topics import TF_STATIC_TOPIC

__all__ = [
    "DEPTH_ENCODINGS",
    "SimulateConfig",
    "SimulationSummary",
    "Topics",
    "simulate",
    "truth_document",
]

#: Depth image encodings ``--depth`` can write (REP 118).
DEPTH_ENCODINGS = ("16UC1", "32FC1")


@dataclass(frozen=True, slots=True)
class Topics:
    """Topic names of the simulated log.

    Attributes:
        compressed_image: ``sensor_msgs/msg/CompressedImage`` (JPEG), the default.
        raw_image: ``sensor_msgs/msg/Image`` mono8, with ``raw_images``.
        camera_info: ``sensor_msgs/msg/CameraInfo``, one per image, same stamp.
        odometry: ``nav_msgs/msg/Odometry``.
        tf_static: ``tf2_msgs/msg/TFMessage``, once, latched.
        depth_image: ``sensor_msgs/msg/Image`` depth registered to the camera, with ``depth``.
    """

    compressed_image: str = "/camera/image_raw/compressed"
    raw_image: str = "/camera/image_raw"
    camera_info: str = "/camera/camera_info"
    odometry: str = "/odom"
    tf_static: str = TF_STATIC_TOPIC
    depth_image: str = "/camera/depth/image_raw"


@dataclass(frozen=True, slots=True)
class SimulateConfig:
    """Everything :func:`simulate` needs.

    Attributes:
        out: the log to write (a file for ``mcap``, a directory for rosbag2 formats).
        scenario: what to simulate.
        format: key of :data:`ratkf_cli.simulate.writer.FORMATS`.
        raw_images: write ``sensor_msgs/msg/Image`` mono8 instead of JPEG CompressedImage.
        jpeg_quality: JPEG quality 1..100.
        overwrite: replace an existing ``out`` and truth file.
        truth_path: truth file; ``None`` = :func:`default_truth_path` of ``out``.
        topics: topic names.
        depth: also write a depth image per image (same stamp, pixel grid and CameraInfo).
        depth_encoding: ``16UC1`` (millimetres, 0 = no return) or ``32FC1`` (metres, NaN).
    """

    out: Path
    scenario: Scenario = field(default_factory=CorridorScenario)
    format: str = "mcap"
    raw_images: bool = False
    jpeg_quality: int = 90
    overwrite: bool = False
    truth_path: Path | None = None
    topics: Topics = field(default_factory=Topics)
    depth: bool = False
    depth_encoding: str = "16UC1"

    def __post_init__(self) -> None:
        if self.depth_encoding not in DEPTH_ENCODINGS:
            raise ConfigError(
                f"unknown depth encoding {self.depth_encoding!r} "
                f"(known: {', '.join(DEPTH_ENCODINGS)})"
            )
        if self.format not in FORMATS:
            raise ConfigError(f"unknown format {self.format!r} (known: {', '.join(FORMATS)})")
        if self.format == "bag" and self.out.suffix != ".bag":
            raise ConfigError(f"{self.out}: a ROS 1 bag's name must end in .bag")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"JPEG quality must be 1..100, got {self.jpeg_quality!r}")

    @property
    def resolved_truth_path(self) -> Path:
        """The truth file that will be written."""
        return self.truth_path if self.truth_path is not None else default_truth_path(self.out)

    @property
    def image_topic(self) -> str:
        """The image topic actually written."""
        return self.topics.raw_image if self.raw_images else self.topics.compressed_image


@dataclass(frozen=True, slots=True)
class SimulationSummary:
    """What :func:`simulate` wrote.

    Attributes:
        out: the log.
        truth_path: the truth file.
        format: the log format.
        frames: images written.
        odometry: odometry messages written.
        messages: all messages written.
        start_ns: first log time, ns.
        end_ns: last log time, ns.
        size_bytes: size of the log (all files of a bag directory), bytes.
        render_ms: mean render time per image (ray cast + texture + noise), ms.
        topic_counts: messages per topic.
    """

    out: Path
    truth_path: Path
    format: str
    frames: int
    odometry: int
    messages: int
    start_ns: int
    end_ns: int
    size_bytes: int
    render_ms: float
    topic_counts: dict[str, int]

    @property
    def duration_s(self) -> float:
        """Span of the log times, s."""
        return (self.end_ns - self.start_ns) / 1e9


def truth_document(config: SimulateConfig) -> dict[str, Any]:
    """The truth JSON document of ``config`` (see ``sample_logs/README.md`` for the layout)."""
    # Long: the truth document is one literal JSON layout (sample_logs/README.md)
    sc = config.scenario
    cam = sc.camera_model()
    stamps = sc.image_stamps_ns()
    poses = sc.camera_poses(stamps)
    odom = sc.odometry()
    statics = sc.static_transforms()
    chain = statics[0][2]
    for _, _, tf in statics[1:]:
        chain = chain @ tf
    params = sc.to_json()
    return {
        "schema": TRUTH_SCHEMA,
        "schema_version": TRUTH_SCHEMA_VERSION,
        "generator": f"ratkf {__version__} simulate",
        "scenario": params,
        "world_frame": WORLD_FRAME,
        "base_frame": BASE_FRAME,
        "camera_frame": cam.frame_id,
        "log": {
            "name": config.out.name,
            "format": config.format,
            "topics": {
                "image": config.image_topic,
                "image_type": "sensor_msgs/msg/Image"
                if config.raw_images
                else "sensor_msgs/msg/CompressedImage",
                "camera_info": config.topics.camera_info,
                "odometry": config.topics.odometry,
                "tf_static": config.topics.tf_static,
            },
            **(
                {"depth_image": config.topics.depth_image, "depth_encoding": config.depth_encoding}
                if config.depth
                else {}
            ),
            "image_count": int(stamps.size),
            "odometry_count": int(odom.stamps_ns.size),
        },
        "camera": {
            "model": cam.distortion_model,
            "frame_id": cam.frame_id,
            "width": cam.width,
            "height": cam.height,
            "K": cam.K.tolist(),
            "D": cam.D.tolist(),
        },
        "extrinsics": {
            "static_transforms": [
                {
                    "parent": p,
                    "child": c,
                    "translation": tf.translation.tolist(),
                    "quat_xyzw": tf.quat_xyzw.tolist(),
                }
                for p, c, tf in statics
            ],
            "base_to_camera": {
                "parent": BASE_FRAME,
                "child": cam.frame_id,
                "translation": chain.translation.tolist(),
                "quat_xyzw": chain.quat_xyzw.tolist(),
            },
        },
        "noise": {
            "odometry_pose_covariance": odom.pose_covariance.tolist(),
            "odometry_position_sigma_m": params.get("odom_position_sigma_m"),
            "odometry_rotation_sigma_deg": params.get("odom_rotation_sigma_deg"),
            "odometry_rotation_convention": "R_reported = exp(dtheta) R_true, dtheta about the "
            "world axes (left perturbation)",
            "image_noise_sigma": params.get("image_noise_sigma"),
            "blur_sigma_px": params.get("blur_sigma_px"),
        },
        "scene": {"rectangles": sc.geometry().to_json()},
        "camera_poses": [
            {"stamp_ns": int(s), "position": p.tolist(), "quat_xyzw": q.tolist()}
            for s, p, q in zip(stamps, poses.translation, poses.rotation.as_quat(), strict=True)
        ],
        "base_poses": [
            {"stamp_ns": int(s), "position": p.tolist(), "quat_xyzw": q.tolist()}
            for s, p, q in zip(
                odom.stamps_ns, odom.true_positions, odom.true_quat_xyzw, strict=True
            )
        ],
    }


def _size_bytes(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


# Order of messages that share a log time: transforms, odometry, camera info, image, depth.
_PRIO_TF, _PRIO_ODOM, _PRIO_INFO, _PRIO_IMAGE, _PRIO_DEPTH = range(5)


def simulate(
    config: SimulateConfig, progress: Callable[[int, int], None] | None = None
) -> SimulationSummary:
    """Simulate ``config.scenario`` and write the log and its truth file.

    The output is a pure function of ``config`` (no wall clock, no unseeded randomness): the
    same config gives byte-identical files.

    Args:
        config: what to write where.
        progress: called as ``progress(images_done, images_total)`` after each image.

    Returns:
        A summary of what was written.

    Raises:
        LogWriteError: existing output without ``overwrite``, or a write failure.
        ConfigError: invalid scenario parameters.
    """
    # Long: one render-and-write loop serves every container and truth source
    sc = config.scenario
    truth_path = config.resolved_truth_path
    check_target(config.out, overwrite=config.overwrite)
    if truth_path.exists() and not config.overwrite:
        raise LogWriteError(f"{truth_path}: already exists (use --force to overwrite)")

    camera = sc.camera_model()
    params = sc.to_json()
    renderer = Renderer(sc.textured_scene(), camera, sc.render_settings())
    stamps = sc.image_stamps_ns()
    cam_poses = sc.camera_poses(stamps)
    rot_wc = cam_poses.rotation.as_matrix()
    odom = sc.odometry()
    twist_cov = np.zeros((6, 6))
    truth_text = dumps_truth(truth_document(config))
    topics = config.topics

    events: list[tuple[int, int, int]] = [(int(odom.stamps_ns[0]), _PRIO_TF, 0)]
    events += [(int(s), _PRIO_ODOM, j) for j, s in enumerate(odom.stamps_ns)]
    events += [(int(s), _PRIO_INFO, k) for k, s in enumerate(stamps)]
    events += [(int(s), _PRIO_IMAGE, k) for k, s in enumerate(stamps)]
    if config.depth:
        events += [(int(s), _PRIO_DEPTH, k) for k, s in enumerate(stamps)]
    events.sort()

    metadata = {
        "ratkf.simulate": {
            "scenario": sc.name,
            "seed": str(sc.seed),
            "ratkf_version": __version__,
            "truth_file": truth_path.name,
            "parameters": json.dumps(params, sort_keys=True),
        }
    }
    counts: dict[str, int] = {}
    render_s = 0.0
    with open_log_writer(
        config.out, config.format, overwrite=config.overwrite, metadata=metadata
    ) as sink:
        t_tf = sink.add_topic(topics.tf_static, "tf2_msgs/msg/TFMessage", latched=True)
        t_odom = sink.add_topic(topics.odometry, "nav_msgs/msg/Odometry")
        t_info = sink.add_topic(topics.camera_info, "sensor_msgs/msg/CameraInfo")
        image_type = (
            "sensor_msgs/msg/Image" if config.raw_images else "sensor_msgs/msg/CompressedImage"
        )
        t_img = sink.add_topic(config.image_topic, image_type)
        t_depth = (
            sink.add_topic(topics.depth_image, "sensor_msgs/msg/Image") if config.depth else -1
        )
        depth_m = None
        for stamp_ns, prio, i in events:
            if prio == _PRIO_TF:
                sink.write(t_tf, stamp_ns, messages.tf_message(stamp_ns, sc.static_transforms()))
                name = topics.tf_static
            elif prio == _PRIO_ODOM:
                msg = messages.odometry(
                    stamp_ns,
                    WORLD_FRAME,
                    BASE_FRAME,
                    odom.positions[i],
                    odom.quat_xyzw[i],
                    odom.pose_covariance,
                    odom.linear_body[i],
                    odom.angular_body[i],
                    twist_cov,
                )
                sink.write(t_odom, stamp_ns, msg)
                name = topics.odometry
            elif prio == _PRIO_INFO:
                sink.write(t_info, stamp_ns, messages.camera_info(stamp_ns, camera))
                name = topics.camera_info
            elif prio == _PRIO_DEPTH:
                if depth_m is None:  # pragma: no cover - the image of this stamp came first
                    raise LogWriteError(f"{config.out}: depth of image {i} not rendered")
                msg = messages.depth_image(
                    stamp_ns, camera.frame_id, depth_m, config.depth_encoding
                )
                sink.write(t_depth, stamp_ns, msg)
                name = topics.depth_image
            else:
                t0 = time.perf_counter()  # timing for the summary only, never written
                cast = renderer.cast(rot_wc[i], cam_poses.translation[i])
                img = renderer.render(rot_wc[i], cam_poses.translation[i], i, cast)
                depth_m = renderer.optical_depth(cast) if config.depth else None
                render_s += time.perf_counter() - t0
                if config.raw_images:
                    msg = messages.mono8_image(stamp_ns, camera.frame_id, img)
                else:
                    ok, buf = cv2.imencode(
                        ".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality]
                    )
                    if not ok:
                        raise LogWriteError(f"{config.out}: JPEG encoding failed for image {i}")
                    msg = messages.compressed_image(stamp_ns, camera.frame_id, buf.tobytes())
                sink.write(t_img, stamp_ns, msg)
                name = config.image_topic
                if progress is not None:
                    progress(i + 1, int(stamps.size))
            counts[name] = counts.get(name, 0) + 1
    write_text_atomically(truth_path, truth_text, overwrite=True)
    return SimulationSummary(
        out=config.out,
        truth_path=truth_path,
        format=config.format,
        frames=int(stamps.size),
        odometry=int(odom.stamps_ns.size),
        messages=len(events),
        start_ns=events[0][0],
        end_ns=events[-1][0],
        size_bytes=_size_bytes(config.out),
        render_ms=1e3 * render_s / max(1, int(stamps.size)),
        topic_counts=counts,
    )
