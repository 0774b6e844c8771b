"""The ``loop`` scenario: laps of a closed path round a ring corridor, for runs of any length.

The scene is a rectangular ring corridor (``corridor_width_m`` wide, ``height_m`` high)
round a central block of ``2 inner_half_x_m`` by ``2 inner_half_y_m``: outer walls facing
inward, the block's walls facing outward, floor and ceiling as four strips each, and boxes
against the outer walls. The robot drives counter-clockwise along the ring's centre line,
a rounded rectangle whose corners are quarter circles round the block's corners, at
``speed_mps``, lap after lap, with the corridor scenario's yaw weave on top of the path's
heading. Every pose is a closed-form function of time (the truth stays exact) and the
path never leaves the scene, so ``--seconds`` may be hours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ratkf_cli.errors import ConfigError
from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.simulate.scenario import SCENARIOS, CorridorScenario
from ratkf_cli.simulate.scene import Rectangle, SceneGeometry, _axis_rect, box_rectangles

__all__ = ["LoopScenario", "loop_geometry"]


def loop_geometry(
    inner_half_x_m: float, inner_half_y_m: float, corridor_width_m: float, height_m: float
) -> SceneGeometry:
    """The ring corridor round the block ``[-ax, ax] × [-ay, ay]`` (see the module).

    Every ray cast from inside the corridor hits a rectangle.
    """
    ax, ay, w, h = inner_half_x_m, inner_half_y_m, corridor_width_m, height_m
    bx, by = ax + w, ay + w  # outer walls
    rects: list[Rectangle] = [
        # outer walls, normals inward
        _axis_rect("outer_south", (-bx, -by, h), (2 * bx, 0, 0), (0, 0, -h), 0.95),
        _axis_rect("outer_east", (bx, -by, h), (0, 2 * by, 0), (0, 0, -h), 0.9),
        _axis_rect("outer_north", (bx, by, h), (-2 * bx, 0, 0), (0, 0, -h), 1.0),
        _axis_rect("outer_west", (-bx, by, h), (0, -2 * by, 0), (0, 0, -h), 0.9),
    ]
    # the central block: a pillar-like box from floor to ceiling, normals outward
    rects += box_rectangles("block", (0.0, 0.0), (2 * ax, 2 * ay, h), with_top=False, shade=1.05)
    # floor (normal up) and ceiling (normal down) as four strips each: south, north, west, east
    strips = [
        ("south", (-bx, -by), (2 * bx, w)),
        ("north", (-bx, ay), (2 * bx, w)),
        ("west", (-bx, -ay), (w, 2 * ay)),
        ("east", (ax, -ay), (w, 2 * ay)),
    ]
    for name, (x0, y0), (sx, sy) in strips:
        rects.append(_axis_rect(f"floor_{name}", (x0, y0, 0), (sx, 0, 0), (0, sy, 0), 0.85))
        rects.append(_axis_rect(f"ceiling_{name}", (x0, y0 + sy, h), (sx, 0, 0), (0, -sy, 0), 1.1))
    # boxes against the outer walls (clear of the centre line by half a corridor less 0.5 m)
    depth = min(0.5, 0.3 * w)
    for k, fx in enumerate((-0.6, -0.1, 0.45)):
        x = fx * ax
        rects += box_rectangles(
            f"box_s{k}", (x, -by + depth / 2), (0.6, depth, 0.6 + 0.4 * k), shade=0.8
        )
        rects += box_rectangles(
            f"box_n{k}", (-x, by - depth / 2), (0.7, depth, 1.4 - 0.3 * k), shade=1.15
        )
    for k, fy in enumerate((-0.4, 0.5)):
        rects += box_rectangles(
            f"box_e{k}", (bx - depth / 2, fy * ay), (depth, 0.6, 0.9 + 0.5 * k), shade=0.75
        )
        rects += box_rectangles(
            f"box_w{k}", (-bx + depth / 2, -fy * ay), (depth, 0.8, 1.2), shade=1.05
        )
    return SceneGeometry(tuple(rects))


@dataclass(frozen=True, slots=True)
class LoopScenario(CorridorScenario):
    """Laps of a ring corridor (see the module); sensors, noise and lens as the corridor.

    Attributes (beyond :class:`CorridorScenario`'s; its lateral weave is not used and
    must stay 0):
        inner_half_x_m: half length of the central block along x, m.
        inner_half_y_m: half length of the central block along y, m.
        corridor_width_m: width of the ring corridor, m (the path runs along its middle).
        height_m: ceiling height, m.
    """

    weave_amplitude_m: float = 0.0
    texture_px_per_m: float = 150.0
    inner_half_x_m: float = 8.0
    inner_half_y_m: float = 4.0
    corridor_width_m: float = 3.0
    height_m: float = 2.5
    name: str = field(default="loop", init=False)

    def _check_path(self) -> None:
        for key in ("inner_half_x_m", "inner_half_y_m", "corridor_width_m", "height_m"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"scenario {self.name}: {key} must be > 0, got {value!r}")
        if self.camera_xyz_m[2] >= self.height_m:
            raise ConfigError(f"scenario {self.name}: the camera is above the ceiling")
        if self.weave_amplitude_m != 0.0:
            raise ConfigError(f"scenario {self.name}: the loop has no lateral weave")
        if not (math.isfinite(self.speed_mps) and self.speed_mps >= 0):
            raise ConfigError(f"scenario {self.name}: speed_mps must be >= 0")

    # ----------------------------------------------------------------- path
    @property
    def _radius(self) -> float:
        return self.corridor_width_m / 2.0

    def _segments(self) -> NDArray[np.float64]:
        """``(8, 2)``: start arc length (m) and length of each segment of a lap (straights
        and quarter arcs, alternating, from ``(-ax, -ay - r)`` heading +x)."""
        ax, ay, r = self.inner_half_x_m, self.inner_half_y_m, self._radius
        lengths = np.array([2 * ax, 0.5 * math.pi * r, 2 * ay, 0.5 * math.pi * r] * 2)
        starts = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
        return np.stack([starts, lengths], axis=1)

    @property
    def lap_length_m(self) -> float:
        """Length of one lap, m."""
        return 4 * (self.inner_half_x_m + self.inner_half_y_m) + 2 * math.pi * self._radius

    def _path(
        self, t: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Position ``(N, 3)``, unwrapped heading ``(N,)`` and heading rate ``(N,)`` at ``t``."""
        ax, ay, r = self.inner_half_x_m, self.inner_half_y_m, self._radius
        lap = self.lap_length_m
        s_total = self.speed_mps * t
        laps = np.floor(s_total / lap)
        s = s_total - laps * lap
        seg = self._segments()
        k = np.clip(np.searchsorted(seg[:, 0], s, side="right") - 1, 0, 7)
        u = s - seg[k, 0]  # arc length into the segment
        # segment j: straight (even j) from its start point along its heading, or a quarter
        # arc (odd j) round a block corner; the heading turns by pi/2 per arc
        side = k // 2  # 0 south, 1 east, 2 north, 3 west
        heading0 = side * (0.5 * math.pi)
        corners = np.array([[ax, -ay], [ax, ay], [-ax, ay], [-ax, -ay]])  # arc centres
        starts = np.array([[-ax, -ay - r], [ax + r, -ay], [ax, ay + r], [-ax - r, ay]])
        straight = (k % 2) == 0
        phi = np.where(straight, 0.0, u / r)  # angle turned on the arc
        heading = heading0 + phi
        direction = np.stack([np.cos(heading0), np.sin(heading0)], axis=1)
        p_straight = starts[side] + u[:, None] * direction
        radial = heading - 0.5 * math.pi  # from the arc centre to the robot
        p_arc = corners[side] + r * np.stack([np.cos(radial), np.sin(radial)], axis=1)
        xy = np.where(straight[:, None], p_straight, p_arc)
        pos = np.concatenate([xy, np.zeros((t.size, 1))], axis=1)
        rate = np.where(straight, 0.0, self.speed_mps / r)
        return pos, heading + laps * (2 * math.pi), rate

    # ----------------------------------------------------------------- motion
    def base_poses(self, stamps_ns: NDArray[np.int64]) -> RigidTransform:
        """True ``odom ← base_link`` at ``stamps_ns``: on the path, heading along it plus
        the yaw weave."""
        t = self._seconds_since_start(stamps_ns)
        pos, heading, _ = self._path(t)
        wy = 2 * math.pi / self.yaw_weave_period_s
        yaw = heading + math.radians(self.yaw_weave_deg) * np.sin(wy * t)
        return RigidTransform(Rotation.from_euler("z", yaw[:, None]), pos)

    def base_twists(
        self, stamps_ns: NDArray[np.int64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """True velocity of ``base_link`` in ``base_link``: ``(linear (N,3) m/s,
        angular (N,3) rad/s)`` (the derivatives of :meth:`base_poses`)."""
        t = self._seconds_since_start(stamps_ns)
        _, heading, rate = self._path(t)
        wy = 2 * math.pi / self.yaw_weave_period_s
        v = self.speed_mps
        vel_w = np.stack([v * np.cos(heading), v * np.sin(heading), np.zeros_like(t)], axis=1)
        yaw_rate = rate + math.radians(self.yaw_weave_deg) * wy * np.cos(wy * t)
        linear = self.base_poses(stamps_ns).rotation.inv().apply(vel_w)
        angular = np.stack([np.zeros_like(t), np.zeros_like(t), yaw_rate], axis=1)
        return linear, angular

    # ----------------------------------------------------------------- scene
    def geometry(self) -> SceneGeometry:
        """The ring corridor (:func:`loop_geometry`)."""
        return loop_geometry(
            self.inner_half_x_m, self.inner_half_y_m, self.corridor_width_m, self.height_m
        )


SCENARIOS["loop"] = LoopScenario
