"""Textured 3-D scenes made of planar rectangles, and exact ray casting against them.

A scene is a list of :class:`Rectangle` (geometry, all in the world frame, metres) and one
procedural grey texture per rectangle (:class:`TexturedScene`). The geometry alone is what the
truth file stores and what scoring uses (:meth:`SceneGeometry.intersect`); the textures are only
needed to render images and are regenerated from the seed.

Texture coordinates: a rectangle with corners ``c0 c1 c2 c3`` (counter-clockwise seen from its
front side) has ``edge_u = c1 - c0`` and ``edge_v = c3 - c0``. Its texture is an image of
``rows = ceil(|edge_v| * px_per_m)`` by ``cols = ceil(|edge_u| * px_per_m)`` texels; texel
``(row i, col j)`` covers ``[j, j + 1) / px_per_m`` metres along ``edge_u`` and
``[i, i + 1) / px_per_m`` along ``edge_v``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import ConfigError

__all__ = [
    "Rectangle",
    "SceneGeometry",
    "TexturedScene",
    "box_rectangles",
    "corridor_geometry",
    "make_texture",
    "make_textured_scene",
]

#: Rays closer to parallel with a plane than this (``|cos|``) never hit it.
_PARALLEL_EPS = 1e-12
#: Hits nearer than this along the ray (metres) are ignored (self-intersection guard).
_MIN_DEPTH_M = 1e-9
#: Relative tolerance on the rectangle bounds (keeps hits exactly on a shared edge).
_EDGE_EPS = 1e-9


@dataclass(frozen=True, slots=True, eq=False)
class Rectangle:
    """One planar rectangle of the scene.

    Attributes:
        name: label, unique in the scene (``floor``, ``wall_left``, ``box0_top`` ...).
        corners: ``(4, 3)`` corners ``c0 c1 c2 c3`` in order around the rectangle, world frame,
            metres. The front side is the one ``cross(c1 - c0, c3 - c0)`` points to.
        shade: brightness factor baked into the texture (1 = as generated).
    """

    name: str
    corners: NDArray[np.float64]
    shade: float = 1.0
    origin: NDArray[np.float64] = field(init=False, repr=False)
    edge_u: NDArray[np.float64] = field(init=False, repr=False)
    edge_v: NDArray[np.float64] = field(init=False, repr=False)
    normal: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        c = np.asarray(self.corners, dtype=np.float64)
        if c.shape != (4, 3) or not np.isfinite(c).all():
            raise ConfigError(f"rectangle {self.name!r}: corners must be a finite (4, 3) array")
        eu, ev = c[1] - c[0], c[3] - c[0]
        lu, lv = float(np.linalg.norm(eu)), float(np.linalg.norm(ev))
        if lu <= 0 or lv <= 0:
            raise ConfigError(f"rectangle {self.name!r}: degenerate corners {c.tolist()!r}")
        if abs(float(eu @ ev)) > 1e-9 * lu * lv or not np.allclose(c[2], c[1] + ev, atol=1e-9):
            raise ConfigError(
                f"rectangle {self.name!r}: corners {c.tolist()!r} are not a rectangle"
            )
        n = np.cross(eu, ev)
        object.__setattr__(self, "corners", c)
        object.__setattr__(self, "origin", c[0].copy())
        object.__setattr__(self, "edge_u", eu)
        object.__setattr__(self, "edge_v", ev)
        object.__setattr__(self, "normal", n / np.linalg.norm(n))

    @property
    def size_m(self) -> tuple[float, float]:
        """``(length along edge_u, length along edge_v)``, metres."""
        return float(np.linalg.norm(self.edge_u)), float(np.linalg.norm(self.edge_v))


def _hits_one(
    rect: Rectangle,
    origins: NDArray[np.float64],
    dirs: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Ray/rectangle hits: ``(t (N,), a (N,), b (N,))``; ``t = inf`` where there is no hit.

    ``a`` and ``b`` are the hit's fractions along ``edge_u`` and ``edge_v`` (0..1).
    """
    denom = dirs @ rect.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((rect.origin - origins) @ rect.normal) / denom
        q = origins + t[:, None] * dirs - rect.origin
        a = (q @ rect.edge_u) / float(rect.edge_u @ rect.edge_u)
        b = (q @ rect.edge_v) / float(rect.edge_v @ rect.edge_v)
        ok = (
            (np.abs(denom) > _PARALLEL_EPS)
            & (t > _MIN_DEPTH_M)
            & (a >= -_EDGE_EPS)
            & (a <= 1 + _EDGE_EPS)
            & (b >= -_EDGE_EPS)
            & (b <= 1 + _EDGE_EPS)
        )
    return np.where(ok, t, np.inf), a, b


@dataclass(frozen=True, slots=True, eq=False)
class SceneGeometry:
    """The rectangles of a scene (no textures): what truth files hold and scoring uses.

    Attributes:
        rectangles: the scene's rectangles; their position in this tuple is the surface index.
    """

    rectangles: tuple[Rectangle, ...]

    def __post_init__(self) -> None:
        names = [r.name for r in self.rectangles]
        if len(set(names)) != len(names):
            raise ConfigError(f"scene rectangle names are not unique: {names!r}")

    def intersect(
        self, origins: NDArray[np.float64], dirs: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """Cast rays and return their nearest hits (both sides of every rectangle count).

        Args:
            origins: ``(N, 3)`` or ``(3,)`` ray origins, world frame, metres.
            dirs: ``(N, 3)`` ray directions, world frame (any non-zero length).

        Returns:
            ``points`` ``(N, 3)`` hit points (NaN for a miss), ``depth`` ``(N,)`` distance from
            the origin along the ray, metres (``inf`` for a miss), and ``index`` ``(N,)`` the
            surface index into :attr:`rectangles` (``-1`` for a miss).
        """
        d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
        n = d.shape[0]
        o = np.broadcast_to(np.asarray(origins, dtype=np.float64), (n, 3))
        with np.errstate(divide="ignore", invalid="ignore"):
            d = d / np.linalg.norm(d, axis=1, keepdims=True)
        best_t = np.full(n, np.inf)
        best_k = np.full(n, -1, dtype=np.int64)
        for k, rect in enumerate(self.rectangles):
            t, _, _ = _hits_one(rect, o, d)
            closer = t < best_t
            best_t[closer] = t[closer]
            best_k[closer] = k
        points = o + np.where(np.isfinite(best_t), best_t, np.nan)[:, None] * d
        return points, best_t, best_k

    def to_json(self) -> list[dict[str, object]]:
        """JSON-ready list: ``{"index", "name", "corners" (4x3), "normal" (3)}`` per rectangle."""
        return [
            {
                "index": k,
                "name": r.name,
                "corners": r.corners.tolist(),
                "normal": r.normal.tolist(),
            }
            for k, r in enumerate(self.rectangles)
        ]

    @staticmethod
    def from_json(items: Sequence[dict[str, object]]) -> SceneGeometry:
        """Inverse of :meth:`to_json` (raises :class:`ConfigError` on a bad rectangle)."""
        rects = []
        for item in items:
            corners = np.asarray(item["corners"], dtype=np.float64)
            rects.append(Rectangle(str(item["name"]), corners))
        return SceneGeometry(tuple(rects))


def _axis_rect(
    name: str, c0: Sequence[float], eu: Sequence[float], ev: Sequence[float], shade: float = 1.0
) -> Rectangle:
    o = np.asarray(c0, dtype=np.float64)
    u = np.asarray(eu, dtype=np.float64)
    v = np.asarray(ev, dtype=np.float64)
    return Rectangle(name, np.stack([o, o + u, o + u + v, o + v]), shade)


def box_rectangles(
    name: str,
    center_xy: tuple[float, float],
    size_xyz: tuple[float, float, float],
    *,
    with_top: bool = True,
    shade: float = 1.0,
) -> list[Rectangle]:
    """The faces of an axis-aligned box standing on the floor (``z = 0``), normals outward.

    Args:
        name: prefix of the face names (``<name>_top``, ``<name>_xneg`` ...).
        center_xy: centre of the footprint, metres.
        size_xyz: edge lengths along x, y, z, metres.
        with_top: include the top face (leave it out for a pillar that meets the ceiling).
        shade: brightness factor of the faces.

    Returns:
        4 side faces and, unless ``with_top`` is false, the top face (no bottom face).
    """
    cx, cy = center_xy
    sx, sy, sz = size_xyz
    x0, x1, y0, y1 = cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2
    faces = [
        _axis_rect(f"{name}_xneg", (x0, y1, 0), (0, -sy, 0), (0, 0, sz), shade),
        _axis_rect(f"{name}_xpos", (x1, y0, 0), (0, sy, 0), (0, 0, sz), shade),
        _axis_rect(f"{name}_yneg", (x0, y0, 0), (sx, 0, 0), (0, 0, sz), shade),
        _axis_rect(f"{name}_ypos", (x1, y1, 0), (-sx, 0, 0), (0, 0, sz), shade),
    ]
    if with_top:
        faces.append(_axis_rect(f"{name}_top", (x0, y0, sz), (sx, 0, 0), (0, sy, 0), shade * 1.1))
    return faces


def corridor_geometry(
    *,
    x_range_m: tuple[float, float] = (-3.0, 10.0),
    half_width_m: float = 1.5,
    height_m: float = 2.5,
    boxes: bool = True,
) -> SceneGeometry:
    """A closed corridor along +x with optional boxes and a pillar, all normals facing inward.

    Floor ``z = 0``, ceiling ``z = height_m``, walls ``y = ±half_width_m`` (left is ``+y``),
    end wall at ``x_range_m[1]`` and a back wall at ``x_range_m[0]``; so every ray cast from
    inside hits something.

    Args:
        x_range_m: extent of the corridor along x, metres.
        half_width_m: half of the corridor width, metres.
        height_m: ceiling height, metres.
        boxes: add boxes along the left wall, a pillar and a crate near the end wall.
    """
    xa, xb = x_range_m
    w, h = half_width_m, height_m
    length, width = xb - xa, 2 * w
    if length <= 0 or w <= 0 or h <= 0:
        raise ConfigError(f"corridor: bad dimensions x={x_range_m!r} half_width={w!r} height={h!r}")
    rects = [
        _axis_rect("floor", (xa, -w, 0), (length, 0, 0), (0, width, 0), 0.85),
        _axis_rect("ceiling", (xa, w, h), (length, 0, 0), (0, -width, 0), 1.1),
        _axis_rect("wall_left", (xa, w, 0), (length, 0, 0), (0, 0, h), 1.0),
        _axis_rect("wall_right", (xa, -w, h), (length, 0, 0), (0, 0, -h), 0.95),
        _axis_rect("wall_end", (xb, w, 0), (0, -width, 0), (0, 0, h), 0.9),
        _axis_rect("wall_back", (xa, -w, 0), (0, width, 0), (0, 0, h), 0.9),
    ]
    if boxes:
        rects += box_rectangles("box0", (2.6, w - 0.25), (0.5, 0.5, 1.4), shade=0.8)
        rects += box_rectangles("box1", (4.0, w - 0.3), (0.6, 0.6, 0.9), shade=1.15)
        rects += box_rectangles("pillar", (5.8, w - 0.5), (0.3, 0.3, h), with_top=False)
        rects += box_rectangles("box2", (7.4, w - 0.4), (0.8, 0.8, 0.6), shade=0.75)
        rects += box_rectangles("crate", (8.8, 0.3), (0.6, 0.6, 1.2), shade=1.05)
    return SceneGeometry(tuple(rects))


def make_texture(
    rows: int, cols: int, rng: np.random.Generator, *, px_per_m: float = 200.0, shade: float = 1.0
) -> NDArray[np.uint8]:
    """A procedural grey texture with strong corners at several scales.

    Layers: smooth low-frequency shading, filled and outlined rectangles (4 to 40 cm), discs
    and dark spots (2 to 15 cm), and a fine speckle; then a 0.6-texel blur so the texture is
    band-limited before it is sampled.

    Args:
        rows: texture height, texels.
        cols: texture width, texels.
        rng: seeded generator (the texture is a pure function of its state).
        px_per_m: texels per metre (sets the physical size of the patterns).
        shade: brightness factor.

    Returns:
        ``(rows, cols)`` uint8 image.
    """
    area_m2 = rows * cols / px_per_m**2
    # Smooth shading: a coarse random grid upsampled with cubic interpolation.
    gr, gc = max(2, rows // 60 + 2), max(2, cols // 60 + 2)
    coarse = rng.uniform(-28.0, 28.0, size=(gr, gc)).astype(np.float32)
    img = 128.0 + cv2.resize(coarse, (cols, rows), interpolation=cv2.INTER_CUBIC)
    img = np.clip(img, 0, 255).astype(np.float32)

    def m2px(lo: float, hi: float, n: int) -> NDArray[np.int64]:
        return np.maximum(1, (rng.uniform(lo, hi, n) * px_per_m).round().astype(np.int64))

    # Rectangles: many small and medium ones, filled, a fifth only outlined.
    n_rect = int(round(34 * area_m2)) + 1
    xs = rng.integers(-20, cols, n_rect)
    ys = rng.integers(-20, rows, n_rect)
    ws, hs = m2px(0.04, 0.40, n_rect), m2px(0.04, 0.40, n_rect)
    levels = rng.choice(np.array([15.0, 45.0, 80.0, 175.0, 215.0, 245.0]), n_rect)
    levels = levels + rng.uniform(-12, 12, n_rect)
    outline = rng.random(n_rect) < 0.2
    for x, y, w, h, g, o in zip(xs, ys, ws, hs, levels, outline, strict=True):
        thickness = max(2, int(0.012 * px_per_m)) if o else -1
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), float(g), thickness)
    # Discs and dark spots.
    n_disc = int(round(18 * area_m2)) + 1
    cxs, cys = rng.integers(0, cols, n_disc), rng.integers(0, rows, n_disc)
    radii = m2px(0.01, 0.075, n_disc)
    discs = rng.uniform(0, 255, n_disc)
    for x, y, r, g in zip(cxs, cys, radii, discs, strict=True):
        cv2.circle(img, (int(x), int(y)), int(r), float(g), -1, cv2.LINE_AA)
    # Fine speckle.
    img += rng.normal(0.0, 7.0, size=img.shape).astype(np.float32)
    img = np.asarray(cv2.GaussianBlur(img, (0, 0), 0.6), dtype=np.float32)
    out: NDArray[np.uint8] = np.clip(img * shade, 0, 255).round().astype(np.uint8)
    return out


@dataclass(frozen=True, slots=True, eq=False)
class TexturedScene:
    """Scene geometry with one texture per rectangle.

    Attributes:
        geometry: the rectangles.
        textures: one ``(rows, cols)`` uint8 texture per rectangle, in the same order.
        px_per_m: texels per metre along both edges of every rectangle.
    """

    geometry: SceneGeometry
    textures: tuple[NDArray[np.uint8], ...]
    px_per_m: float

    def __post_init__(self) -> None:
        if len(self.textures) != len(self.geometry.rectangles):
            raise ConfigError(
                f"{len(self.textures)} textures for {len(self.geometry.rectangles)} rectangles"
            )


def texture_shape(rect: Rectangle, px_per_m: float) -> tuple[int, int]:
    """``(rows, cols)`` of the texture of ``rect`` at ``px_per_m`` texels per metre."""
    lu, lv = rect.size_m
    return max(1, math.ceil(lv * px_per_m - 1e-9)), max(1, math.ceil(lu * px_per_m - 1e-9))


def make_textured_scene(
    geometry: SceneGeometry, *, seed: int, px_per_m: float = 200.0
) -> TexturedScene:
    """Generate the textures of ``geometry`` deterministically from ``seed``.

    Each rectangle gets its own generator spawned from ``SeedSequence([seed, 1])`` so a texture
    does not change when rectangles are added after it.
    """
    if px_per_m <= 0:
        raise ConfigError(f"texture resolution must be positive, got {px_per_m!r} px/m")
    children = np.random.SeedSequence([seed, 1]).spawn(len(geometry.rectangles))
    textures = []
    for rect, ss in zip(geometry.rectangles, children, strict=True):
        rows, cols = texture_shape(rect, px_per_m)
        textures.append(
            make_texture(rows, cols, np.random.default_rng(ss), px_per_m=px_per_m, shade=rect.shade)
        )
    return TexturedScene(geometry, tuple(textures), px_per_m)
