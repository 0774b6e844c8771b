"""Scenarios: what the simulated robot does, what it carries and what it sees.

A scenario is a frozen description (all times integer nanoseconds, lengths metres); every
trajectory is a closed-form function of time, so the truth at any stamp is exact. Frames
follow REP 103/105: world ``odom`` (x forward along the corridor, z up), robot ``base_link``
(x forward, y left, z up), ``camera_link`` (x forward) and ``camera_optical_frame``
(z forward, x right, y down).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ratkf_cli.errors import ConfigError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.simulate.render import RenderSettings
from ratkf_cli.simulate.scene import (
    SceneGeometry,
    TexturedScene,
    corridor_geometry,
    make_textured_scene,
)

__all__ = [
    "BASE_FRAME",
    "CAMERA_LINK_FRAME",
    "CAMERA_OPTICAL_FRAME",
    "OPTICAL_QUAT_XYZW",
    "SCENARIOS",
    "WORLD_FRAME",
    "CorridorScenario",
    "OdometryTrack",
    "Scenario",
]

WORLD_FRAME = "odom"
BASE_FRAME = "base_link"
CAMERA_LINK_FRAME = "camera_link"
CAMERA_OPTICAL_FRAME = "camera_optical_frame"
#: ``camera_link ← camera_optical_frame`` rotation (optical z = link x, x = -y, y = -z).
OPTICAL_QUAT_XYZW = (-0.5, 0.5, -0.5, 0.5)

_NS = 1_000_000_000

#: Lens of ``CorridorScenario.lens`` (``ratkf simulate --camera-model``) other than the
#: default ``plumb_bob`` (which uses ``distortion`` and ``fx``): ``(focal scale, ROS
#: coefficients)``. rational_polynomial: barrel distortion of about 15 % at the corners,
#: monotonic over the image; equidistant: a fisheye (Kannala-Brandt, coefficients of a
#: typical tracking camera) with 0.625 x the focal length, about 120 degrees across.
LENS_PRESETS: dict[str, tuple[float, tuple[float, ...]]] = {
    "rational_polynomial": (1.0, (0.1, -0.02, 0.0005, -0.0003, 0.0, 0.35, 0.0, 0.0)),
    "equidistant": (0.625, (-0.0073, 0.0436, -0.0418, 0.0079)),
}


@dataclass(frozen=True, slots=True, eq=False)
class OdometryTrack:
    """Odometry messages of a run, with the truth they were made from.

    Attributes:
        stamps_ns: ``(N,)`` int64 header stamps (= log times), ns.
        true_positions: ``(N, 3)`` true ``base_link`` origin in ``odom``, m.
        true_quat_xyzw: ``(N, 4)`` true ``odom ← base_link`` rotation.
        positions: ``(N, 3)`` reported (noisy) positions, m.
        quat_xyzw: ``(N, 4)`` reported (noisy) rotations.
        linear_body: ``(N, 3)`` true linear velocity in ``base_link``, m/s.
        angular_body: ``(N, 3)`` true angular velocity in ``base_link``, rad/s.
        pose_covariance: ``(6, 6)`` covariance of the reported pose error (x y z, then rotation
            about the ``odom`` axes), m² and rad²: exactly the distribution the noise is drawn
            from.
    """

    stamps_ns: NDArray[np.int64]
    true_positions: NDArray[np.float64]
    true_quat_xyzw: NDArray[np.float64]
    positions: NDArray[np.float64]
    quat_xyzw: NDArray[np.float64]
    linear_body: NDArray[np.float64]
    angular_body: NDArray[np.float64]
    pose_covariance: NDArray[np.float64]


class Scenario(Protocol):
    """What :func:`ratkf_cli.simulate.simulate` needs from a scenario."""

    @property
    def name(self) -> str:
        """Registry name (``corridor``)."""
        ...

    @property
    def seed(self) -> int:
        """Seed of every random stream of the run."""
        ...

    def to_json(self) -> dict[str, object]:
        """Every parameter, JSON-ready."""
        ...

    def camera_model(self) -> CameraModel:
        """The (true) camera model."""
        ...

    def geometry(self) -> SceneGeometry:
        """Scene rectangles."""
        ...

    def textured_scene(self) -> TexturedScene:
        """Scene rectangles with their textures."""
        ...

    def render_settings(self) -> RenderSettings:
        """Blur, sensor noise and noise seed of the images."""
        ...

    def image_stamps_ns(self) -> NDArray[np.int64]:
        """``(M,)`` image capture stamps, ns."""
        ...

    def odometry(self) -> OdometryTrack:
        """Odometry messages and their truth."""
        ...

    def static_transforms(self) -> list[tuple[str, str, RigidTransform]]:
        """``(parent, child, parent ← child)`` for ``/tf_static``."""
        ...

    def camera_poses(self, stamps_ns: NDArray[np.int64]) -> RigidTransform:
        """True ``world ← camera_optical_frame`` at ``stamps_ns`` (vectorised transform)."""
        ...


@dataclass(frozen=True, slots=True)
class CorridorScenario:
    """A robot driving down a textured corridor with a camera looking ahead-left.

    The robot (``base_link`` on the floor) moves along +x at ``speed_mps`` with a lateral
    sine weave and a yaw that follows the weave plus its own small sine. The camera sits
    ``camera_height_m`` above the floor, yawed ``camera_yaw_deg`` towards the left wall, so
    most scene depths are 1.5 to 6 m.

    Attributes:
        seconds: duration of the run, s (images and odometry both cover it).
        fps: camera rate, Hz.
        odom_rate_hz: odometry rate, Hz (at least 1.5 × ``fps``).
        seed: seed of textures, image noise and odometry noise.
        start_ns: stamp of the first odometry message, ns since the epoch.
        speed_mps: forward speed, m/s.
        weave_amplitude_m: lateral weave amplitude, m.
        weave_period_s: lateral weave period, s.
        yaw_weave_deg: extra yaw oscillation amplitude, degrees.
        yaw_weave_period_s: its period, s.
        camera_xyz_m: ``camera_link`` origin in ``base_link``, m.
        camera_yaw_deg: yaw of ``camera_link`` in ``base_link`` (positive = left), degrees.
        width: image width, px.
        height: image height, px.
        fx: focal length, px (``fy`` = ``fx``).
        distortion: plumb_bob ``(k1, k2, p1, p2, k3)``.
        odom_position_sigma_m: std dev of the odometry position noise per axis, m.
        odom_rotation_sigma_deg: std dev of the odometry rotation noise per axis, degrees.
        image_noise_sigma: sensor noise std dev, grey levels.
        blur_sigma_px: optical blur, px.
        texture_px_per_m: texture resolution, texels per metre.
        boxes: put boxes and a pillar in the corridor.
        lens: camera model: ``plumb_bob`` (``fx``, ``distortion``), or a preset of
            :data:`LENS_PRESETS` (``rational_polynomial``, ``equidistant``).
    """

    seconds: float = 10.0
    fps: float = 10.0
    odom_rate_hz: float = 50.0
    seed: int = 0
    start_ns: int = 1_700_000_000 * _NS
    speed_mps: float = 0.5
    weave_amplitude_m: float = 0.15
    weave_period_s: float = 8.0
    yaw_weave_deg: float = 6.0
    yaw_weave_period_s: float = 5.0
    camera_xyz_m: tuple[float, float, float] = (0.15, 0.0, 1.2)
    camera_yaw_deg: float = 40.0
    width: int = 640
    height: int = 480
    fx: float = 480.0
    distortion: tuple[float, float, float, float, float] = (-0.25, 0.08, 0.0005, -0.0003, 0.0)
    odom_position_sigma_m: float = 0.005
    odom_rotation_sigma_deg: float = 0.1
    image_noise_sigma: float = 2.0
    blur_sigma_px: float = 0.6
    texture_px_per_m: float = 200.0
    boxes: bool = True
    lens: str = "plumb_bob"
    name: str = field(default="corridor", init=False)

    def __post_init__(self) -> None:
        checks = {
            "seconds": self.seconds,
            "fps": self.fps,
            "odom_rate_hz": self.odom_rate_hz,
            "fx": self.fx,
            "texture_px_per_m": self.texture_px_per_m,
        }
        for key, value in checks.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"scenario {self.name}: {key} must be > 0, got {value!r}")
        for key, value in {
            "odom_position_sigma_m": self.odom_position_sigma_m,
            "odom_rotation_sigma_deg": self.odom_rotation_sigma_deg,
            "image_noise_sigma": self.image_noise_sigma,
            "blur_sigma_px": self.blur_sigma_px,
        }.items():
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"scenario {self.name}: {key} must be >= 0, got {value!r}")
        if self.n_images < 1:
            raise ConfigError(
                f"scenario {self.name}: {self.seconds!r} s at {self.fps!r} fps gives no image"
            )
        if self.odom_rate_hz < 1.5 * self.fps:
            raise ConfigError(
                f"scenario {self.name}: odometry rate {self.odom_rate_hz!r} Hz must be at least "
                f"1.5 x the camera rate ({self.fps!r} fps) so every image lies inside odometry"
            )
        if self.width < 16 or self.height < 16:
            raise ConfigError(f"scenario {self.name}: image {self.width}x{self.height} too small")
        if self.lens != "plumb_bob" and self.lens not in LENS_PRESETS:
            raise ConfigError(
                f"scenario {self.name}: unknown lens {self.lens!r} "
                f"(known: plumb_bob, {', '.join(LENS_PRESETS)})"
            )
        if self.seed < 0:
            raise ConfigError(f"scenario {self.name}: seed must be >= 0, got {self.seed!r}")
        self._check_path()

    def _check_path(self) -> None:
        """The corridor is x in [-3, 10]: the robot must stay inside with room to look ahead."""
        if self.speed_mps * self.seconds > 7.0:
            raise ConfigError(
                f"scenario {self.name}: {self.seconds!r} s at {self.speed_mps!r} m/s drives "
                f"{self.speed_mps * self.seconds:.1f} m, more than the corridor allows (7 m; "
                "--scenario loop drives a closed path for any duration)"
            )

    # ----------------------------------------------------------------- time
    @property
    def n_images(self) -> int:
        """Number of images: ``round(seconds * fps)``."""
        return int(round(self.seconds * self.fps))

    @property
    def n_odometry(self) -> int:
        """Number of odometry messages: ``round(seconds * odom_rate_hz)``."""
        return int(round(self.seconds * self.odom_rate_hz))

    @property
    def image_offset_ns(self) -> int:
        """Delay of the first image after the first odometry message: half an odometry
        period, so image stamps fall strictly between odometry stamps."""
        return int(round(0.5 * _NS / self.odom_rate_hz))

    def image_stamps_ns(self) -> NDArray[np.int64]:
        """``(M,)`` int64 image stamps: ``start + offset + round(k * 1e9 / fps)``, ns."""
        base = self.start_ns + self.image_offset_ns
        return np.array(
            [base + int(round(k * _NS / self.fps)) for k in range(self.n_images)], dtype=np.int64
        )

    def odometry_stamps_ns(self) -> NDArray[np.int64]:
        """``(N,)`` int64 odometry stamps: ``start + round(j * 1e9 / rate)``, ns."""
        return np.array(
            [
                self.start_ns + int(round(j * _NS / self.odom_rate_hz))
                for j in range(self.n_odometry)
            ],
            dtype=np.int64,
        )

    def _seconds_since_start(self, stamps_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        return (np.asarray(stamps_ns, dtype=np.int64) - self.start_ns).astype(np.float64) / _NS

    # ----------------------------------------------------------------- motion
    def base_poses(self, stamps_ns: NDArray[np.int64]) -> RigidTransform:
        """True ``odom ← base_link`` at ``stamps_ns`` (a vectorised transform of N poses)."""
        t = self._seconds_since_start(stamps_ns)
        w = 2 * math.pi / self.weave_period_s
        wy = 2 * math.pi / self.yaw_weave_period_s
        a = self.weave_amplitude_m
        pos = np.stack([self.speed_mps * t, a * np.sin(w * t), np.zeros_like(t)], axis=1)
        heading = np.arctan2(a * w * np.cos(w * t), self.speed_mps)
        yaw = heading + math.radians(self.yaw_weave_deg) * np.sin(wy * t)
        return RigidTransform(Rotation.from_euler("z", yaw[:, None]), pos)

    def base_twists(
        self, stamps_ns: NDArray[np.int64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """True velocity of ``base_link`` in ``base_link``: ``(linear (N,3) m/s,
        angular (N,3) rad/s)`` (the derivatives of :meth:`base_poses`)."""
        t = self._seconds_since_start(stamps_ns)
        w = 2 * math.pi / self.weave_period_s
        wy = 2 * math.pi / self.yaw_weave_period_s
        a, v = self.weave_amplitude_m, self.speed_mps
        vel_w = np.stack([np.full_like(t, v), a * w * np.cos(w * t), np.zeros_like(t)], axis=1)
        s = a * w * np.cos(w * t)
        s_dot = -a * w * w * np.sin(w * t)
        # d/dt atan2(s, v); a robot standing still (v = s = 0) keeps its heading
        speed2 = v * v + s * s
        heading_rate = np.divide(v * s_dot, speed2, out=np.zeros_like(t), where=speed2 > 0)
        yaw_rate = heading_rate + math.radians(self.yaw_weave_deg) * wy * np.cos(wy * t)
        rot = self.base_poses(stamps_ns).rotation
        linear = rot.inv().apply(vel_w)
        angular = np.stack([np.zeros_like(t), np.zeros_like(t), yaw_rate], axis=1)
        return linear, angular

    # ----------------------------------------------------------------- sensors
    def base_to_camera_link(self) -> RigidTransform:
        """``base_link ← camera_link``: translation ``camera_xyz_m``, yaw ``camera_yaw_deg``."""
        return RigidTransform(
            Rotation.from_euler("z", math.radians(self.camera_yaw_deg)),
            np.asarray(self.camera_xyz_m, dtype=np.float64),
        )

    @staticmethod
    def camera_link_to_optical() -> RigidTransform:
        """``camera_link ← camera_optical_frame``: the standard optical rotation."""
        return RigidTransform(Rotation.from_quat(OPTICAL_QUAT_XYZW), np.zeros(3))

    def base_to_optical(self) -> RigidTransform:
        """``base_link ← camera_optical_frame``."""
        return self.base_to_camera_link() @ self.camera_link_to_optical()

    def static_transforms(self) -> list[tuple[str, str, RigidTransform]]:
        """The two ``/tf_static`` links: base_link → camera_link → camera_optical_frame."""
        return [
            (BASE_FRAME, CAMERA_LINK_FRAME, self.base_to_camera_link()),
            (CAMERA_LINK_FRAME, CAMERA_OPTICAL_FRAME, self.camera_link_to_optical()),
        ]

    def camera_poses(self, stamps_ns: NDArray[np.int64]) -> RigidTransform:
        """True ``odom ← camera_optical_frame`` at ``stamps_ns`` (vectorised transform)."""
        return self.base_poses(stamps_ns) @ self.base_to_optical()

    def camera_model(self) -> CameraModel:
        """The camera of ``lens`` (plumb_bob by default), ``fx = fy``, principal point at
        the image centre."""
        cx, cy = (self.width - 1) / 2.0, (self.height - 1) / 2.0
        fx, coeffs = self.fx, tuple(self.distortion)
        if self.lens in LENS_PRESETS:
            scale, coeffs = LENS_PRESETS[self.lens]
            fx = self.fx * scale
        K = np.array([[fx, 0.0, cx], [0.0, fx, cy], [0.0, 0.0, 1.0]])
        return CameraModel(
            self.width,
            self.height,
            K,
            np.asarray(coeffs, dtype=float),
            self.lens,
            CAMERA_OPTICAL_FRAME,
        )

    @property
    def odom_pose_covariance(self) -> NDArray[np.float64]:
        """``(6, 6)`` diagonal pose covariance, ROS order (x y z rotX rotY rotZ), m² / rad²."""
        sp = self.odom_position_sigma_m
        sr = math.radians(self.odom_rotation_sigma_deg)
        return np.diag([sp * sp] * 3 + [sr * sr] * 3)

    def odometry(self) -> OdometryTrack:
        """True odometry plus white noise drawn from :attr:`odom_pose_covariance`.

        Each message gets its own independent draw (stream ``SeedSequence([seed, 3])``):
        position ``p + δp`` and rotation ``exp(δθ) R`` with ``δθ`` about the ``odom`` axes.
        """
        stamps = self.odometry_stamps_ns()
        truth = self.base_poses(stamps)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 3]))
        noise = rng.standard_normal((stamps.size, 6))
        sp = self.odom_position_sigma_m
        sr = math.radians(self.odom_rotation_sigma_deg)
        positions = truth.translation + sp * noise[:, :3]
        noisy_rot = Rotation.from_rotvec(sr * noise[:, 3:]) * truth.rotation
        linear, angular = self.base_twists(stamps)
        return OdometryTrack(
            stamps_ns=stamps,
            true_positions=truth.translation,
            true_quat_xyzw=truth.rotation.as_quat(),
            positions=positions,
            quat_xyzw=noisy_rot.as_quat(),
            linear_body=linear,
            angular_body=angular,
            pose_covariance=self.odom_pose_covariance,
        )

    # ----------------------------------------------------------------- scene
    def geometry(self) -> SceneGeometry:
        """The corridor (x from -3 to 10 m, 3 m wide, 2.5 m high) with its boxes."""
        return corridor_geometry(boxes=self.boxes)

    def textured_scene(self) -> TexturedScene:
        """:meth:`geometry` with textures seeded by ``seed``."""
        return make_textured_scene(self.geometry(), seed=self.seed, px_per_m=self.texture_px_per_m)

    def render_settings(self) -> RenderSettings:
        """``blur_sigma_px``, ``image_noise_sigma`` and ``seed`` for the renderer."""
        return RenderSettings(self.blur_sigma_px, self.image_noise_sigma, self.seed)

    def to_json(self) -> dict[str, object]:
        """Every parameter, JSON-ready (tuples as lists)."""
        out: dict[str, object] = {"name": self.name}
        for key in self.__dataclass_fields__:
            if key == "name" or (key == "lens" and self.lens == "plumb_bob"):
                continue  # the default lens is left out: older truth files stay identical
            value = getattr(self, key)
            out[key] = list(value) if isinstance(value, tuple) else value
        return out


#: Scenario classes by ``--scenario`` name (``loop``: :mod:`ratkf_cli.simulate.loop`).
SCENARIOS: dict[str, type[CorridorScenario]] = {"corridor": CorridorScenario}
