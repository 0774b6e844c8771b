"""Render raw (distorted) grey camera images of a :class:`TexturedScene` by ray casting.

Per camera model (once): the unit viewing ray of every raw pixel (``CameraModel.raw_to_rays``,
so the lens model is the one the rest of ratkf uses) and the pixel's angular size. Per frame:
rotate the rays to the world, intersect every front-facing rectangle inside a conservative
pixel window (the distorted bounding box of its projection), sample the textures with
``cv2.remap`` (bilinear) from a mip-mapped texture atlas (trilinear between levels, so distant
and grazing surfaces do not alias), then add a mild optical blur and seeded Gaussian sensor
noise. The image is an instantaneous global-shutter exposure at the given pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import ConfigError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.simulate.scene import Rectangle, TexturedScene

__all__ = ["RenderSettings", "Renderer", "TextureAtlas"]

_GUTTER = 32  #: texels of reflected border around each texture in the atlas (mip safety)
_ATLAS_WIDTH = 4096  #: atlas width, texels (level 0)
_MIP_LEVELS = 4  #: levels 0 (full) to 3 (1/8)
_MIP_BIAS = -0.25  #: added to log2(texels per pixel): slightly sharper than strict anti-aliasing
_Z_NEAR = 1e-3  #: near clipping distance for the pixel windows, metres
_WINDOW_MARGIN = 2  #: pixels added around every window (covers curved, sampled edges)


@dataclass(frozen=True, slots=True)
class RenderSettings:
    """Image formation parameters.

    Attributes:
        blur_sigma_px: Gaussian optical blur, pixels (0 = none).
        noise_sigma: additive white Gaussian sensor noise, grey levels (0 = none).
        seed: seed of the sensor noise; frame ``k`` uses ``SeedSequence([seed, 2, k])``.
    """

    blur_sigma_px: float = 0.6
    noise_sigma: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (self.blur_sigma_px >= 0 and self.noise_sigma >= 0):
            raise ConfigError(
                f"blur and noise must be >= 0, got blur={self.blur_sigma_px!r} "
                f"noise={self.noise_sigma!r}"
            )


@dataclass(frozen=True, slots=True, eq=False)
class TextureAtlas:
    """All textures of a scene packed into one image, with its mip pyramid.

    Attributes:
        levels: ``_MIP_LEVELS`` uint8 images; level ``l`` is ``cv2.pyrDown`` applied ``l`` times,
            so the level-``l`` coordinate of a level-0 point ``x`` is ``x / 2**l``.
        offsets: ``(M, 2)`` float64 ``(col, row)`` of texel ``(0, 0)`` of each rectangle's
            texture in level 0.
        px_per_m: texels per metre.
    """

    levels: tuple[NDArray[np.uint8], ...]
    offsets: NDArray[np.float64]
    px_per_m: float

    @staticmethod
    def build(scene: TexturedScene) -> TextureAtlas:
        """Pack the textures with a shelf packer (tallest first) and build the pyramid."""
        shapes = [t.shape for t in scene.textures]
        order = sorted(range(len(shapes)), key=lambda k: (-shapes[k][0], k))
        g = _GUTTER
        offsets = np.zeros((len(shapes), 2))
        x = y = shelf_h = 0
        for k in order:
            h, w = shapes[k]
            if w + 2 * g > _ATLAS_WIDTH:
                raise ConfigError(
                    f"texture of {scene.geometry.rectangles[k].name!r} is {w} texels wide, "
                    f"more than the atlas ({_ATLAS_WIDTH - 2 * g}); lower px_per_m"
                )
            if x + w + 2 * g > _ATLAS_WIDTH:
                x, y, shelf_h = 0, y + shelf_h, 0
            offsets[k] = (x + g, y + g)
            x += w + 2 * g
            shelf_h = max(shelf_h, h + 2 * g)
        height = y + shelf_h
        height += (-height) % (1 << _MIP_LEVELS)
        atlas = np.zeros((height, _ATLAS_WIDTH), dtype=np.uint8)
        for k, tex in enumerate(scene.textures):
            ox, oy = int(offsets[k, 0]) - g, int(offsets[k, 1]) - g
            padded = cv2.copyMakeBorder(tex, g, g, g, g, cv2.BORDER_REFLECT_101)
            atlas[oy : oy + padded.shape[0], ox : ox + padded.shape[1]] = padded
        levels: list[NDArray[np.uint8]] = [atlas]
        for _ in range(1, _MIP_LEVELS):
            levels.append(np.asarray(cv2.pyrDown(levels[-1]), dtype=np.uint8))
        return TextureAtlas(tuple(levels), offsets, scene.px_per_m)


def _clip_polygon(
    poly: NDArray[np.float64], axis: int, value: float, keep_greater: bool
) -> NDArray[np.float64]:
    """Sutherland-Hodgman clip of a convex polygon ``(K, D)`` against ``p[axis] >= value``
    (or ``<=`` when ``keep_greater`` is false)."""
    if poly.shape[0] == 0:
        return poly
    s = (poly[:, axis] - value) * (1.0 if keep_greater else -1.0)
    out: list[NDArray[np.float64]] = []
    k = poly.shape[0]
    for i in range(k):
        j = (i + 1) % k
        if s[i] >= 0:
            out.append(poly[i])
        if (s[i] >= 0) != (s[j] >= 0):
            f = s[i] / (s[i] - s[j])
            out.append(poly[i] + f * (poly[j] - poly[i]))
    return np.array(out) if out else np.zeros((0, poly.shape[1]))


class Renderer:
    """Ray-casting renderer for one camera model and one scene.

    Args:
        scene: textured scene (world frame).
        camera: the camera model; images are ``(camera.height, camera.width)`` uint8, raw
            (distorted), pixel centres at integer coordinates.
        settings: blur, noise and noise seed.
    """

    def __init__(
        self, scene: TexturedScene, camera: CameraModel, settings: RenderSettings | None = None
    ) -> None:
        self.scene = scene
        self.camera = camera
        self.settings = settings or RenderSettings()
        self.atlas = TextureAtlas.build(scene)
        h, w = camera.height, camera.width
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
        raw = np.stack([uu.ravel(), vv.ravel()], axis=1)
        rays = camera.raw_to_rays(raw).reshape(h, w, 3)
        if not np.isfinite(rays).all() or (rays[..., 2] <= 0).any():
            raise ConfigError(
                f"camera {camera.frame_id!r}: lens model gives invalid rays inside the image"
            )
        #: ``(H, W, 3)`` float32 unit rays, optical frame.
        self.rays_c = rays.astype(np.float32)
        du = np.linalg.norm(np.gradient(rays, axis=1), axis=2)
        dv = np.linalg.norm(np.gradient(rays, axis=0), axis=2)
        #: ``(H, W)`` float32 angular size of each pixel, radians (larger of the two axes).
        self.pixel_angle = np.maximum(du, dv).astype(np.float32)
        xn, yn = rays[..., 0] / rays[..., 2], rays[..., 1] / rays[..., 2]
        #: normalised-coordinate bounding box of the image ``(xmin, xmax, ymin, ymax)``.
        self._norm_box = (float(xn.min()), float(xn.max()), float(yn.min()), float(yn.max()))
        rects = scene.geometry.rectangles
        self._scale = np.array(
            [[r.size_m[0] * scene.px_per_m, r.size_m[1] * scene.px_per_m] for r in rects]
        )

    def _window(
        self, rect: Rectangle, rot_cw: NDArray[np.float64], center_w: NDArray[np.float64]
    ) -> tuple[int, int, int, int] | None:
        """Raw-pixel window ``(x0, x1, y0, y1)`` (end-exclusive) that contains every pixel whose
        ray can hit ``rect``, or ``None`` when none can."""
        q = (rect.corners - center_w) @ rot_cw.T  # camera frame
        poly = _clip_polygon(q, 2, _Z_NEAR, True)
        if poly.shape[0] < 3:
            return None
        norm = poly[:, :2] / poly[:, 2:3]
        xmin, xmax, ymin, ymax = self._norm_box
        norm = _clip_polygon(norm, 0, xmin, True)
        norm = _clip_polygon(norm, 0, xmax, False)
        norm = _clip_polygon(norm, 1, ymin, True)
        norm = _clip_polygon(norm, 1, ymax, False)
        if norm.shape[0] < 3:
            return None
        f = np.linspace(0.0, 1.0, 16, endpoint=False)[:, None]
        nxt = np.roll(norm, -1, axis=0)
        samples = (norm[:, None, :] + f[None] * (nxt - norm)[:, None, :]).reshape(-1, 2)
        raw = self.camera.normalized_to_raw(samples)
        if not np.isfinite(raw).all():
            return 0, self.camera.width, 0, self.camera.height
        m = _WINDOW_MARGIN
        x0 = max(0, math.floor(raw[:, 0].min()) - m)
        x1 = min(self.camera.width, math.ceil(raw[:, 0].max()) + m + 1)
        y0 = max(0, math.floor(raw[:, 1].min()) - m)
        y1 = min(self.camera.height, math.ceil(raw[:, 1].max()) + m + 1)
        if x0 >= x1 or y0 >= y1:
            return None
        return x0, x1, y0, y1

    def cast(
        self, rotation_wc: NDArray[np.float64], center_w: NDArray[np.float64]
    ) -> dict[str, NDArray[np.float32] | NDArray[np.int32]]:
        """Ray cast every pixel.

        Args:
            rotation_wc: ``(3, 3)`` rotation camera (optical) → world.
            center_w: ``(3,)`` camera centre, world frame, metres.

        Returns:
            ``(H, W)`` arrays: ``depth`` distance along the ray (m, ``inf`` = miss), ``index``
            rectangle index (int32, -1 = miss), ``col``/``row`` level-0 atlas coordinates,
            ``cos`` |cosine| of the incidence angle.
        """
        R = np.asarray(rotation_wc, dtype=np.float64)
        o = np.asarray(center_w, dtype=np.float64)
        h, w = self.camera.height, self.camera.width
        dirs = self.rays_c @ R.T.astype(np.float32)
        best_t = np.full((h, w), np.inf, dtype=np.float32)
        best_k = np.full((h, w), -1, dtype=np.int32)
        best_col = np.zeros((h, w), dtype=np.float32)
        best_row = np.zeros((h, w), dtype=np.float32)
        best_cos = np.ones((h, w), dtype=np.float32)
        rot_cw = R.T
        for k, rect in enumerate(self.scene.geometry.rectangles):
            rel = o - rect.origin
            if rel @ rect.normal <= 0:  # back side: hidden behind a front face (closed solids)
                continue
            win = self._window(rect, rot_cw, o)
            if win is None:
                continue
            x0, x1, y0, y1 = win
            d = dirs[y0:y1, x0:x1]
            eu2 = float(rect.edge_u @ rect.edge_u)
            ev2 = float(rect.edge_v @ rect.edge_v)
            proj = np.stack([rect.normal, rect.edge_u / eu2, rect.edge_v / ev2], axis=1)
            dn = d @ proj.astype(np.float32)  # (h, w, 3): d·n, d·u/|u|², d·v/|v|²
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.float32(-(rel @ rect.normal)) / dn[..., 0]
                a = np.float32(rel @ rect.edge_u / eu2) + t * dn[..., 1]
                b = np.float32(rel @ rect.edge_v / ev2) + t * dn[..., 2]
                bt = best_t[y0:y1, x0:x1]
                ok = (t > 0) & (t < bt) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
            if not ok.any():
                continue
            np.copyto(bt, t, where=ok)
            np.copyto(best_k[y0:y1, x0:x1], np.int32(k), where=ok)
            su, sv = self._scale[k]
            ox, oy = self.atlas.offsets[k]
            np.copyto(best_col[y0:y1, x0:x1], np.float32(ox - 0.5) + a * np.float32(su), where=ok)
            np.copyto(best_row[y0:y1, x0:x1], np.float32(oy - 0.5) + b * np.float32(sv), where=ok)
            np.copyto(best_cos[y0:y1, x0:x1], np.abs(dn[..., 0]), where=ok)
        return {"depth": best_t, "index": best_k, "col": best_col, "row": best_row, "cos": best_cos}

    def optical_depth(
        self, cast: dict[str, NDArray[np.float32] | NDArray[np.int32]]
    ) -> NDArray[np.float32]:
        """``(H, W)`` float32 depth along the optical axis (z, m) of a :meth:`cast`, NaN on a
        miss: the ray distance times the ray's z component (REP 118 depth)."""
        z = cast["depth"] * self.rays_c[..., 2]
        return np.where(cast["index"] >= 0, z, np.float32(np.nan)).astype(np.float32)

    def render_clean(
        self,
        rotation_wc: NDArray[np.float64],
        center_w: NDArray[np.float64],
        cast: dict[str, NDArray[np.float32] | NDArray[np.int32]] | None = None,
    ) -> NDArray[np.float32]:
        """Noise-free, blur-free ``(H, W)`` float32 image (grey levels 0..255); ``cast`` reuses
        a :meth:`cast` of the same pose."""
        c = cast if cast is not None else self.cast(rotation_wc, center_w)
        depth, cos = c["depth"], c["cos"]
        hit = c["index"] >= 0
        footprint = np.where(hit, depth, 0) * self.pixel_angle * np.float32(self.atlas.px_per_m)
        footprint = footprint / np.maximum(cos, np.float32(0.02))
        with np.errstate(divide="ignore"):
            level = np.log2(np.maximum(footprint, np.float32(1e-6))) + np.float32(_MIP_BIAS)
        level = np.clip(level, 0, _MIP_LEVELS - 1)
        out = np.zeros(depth.shape, dtype=np.float32)
        col, row = c["col"], c["row"]
        for lv in range(_MIP_LEVELS):
            wgt = np.maximum(np.float32(0), np.float32(1) - np.abs(level - np.float32(lv)))
            if not wgt.any():
                continue
            s = np.float32(1.0 / (1 << lv))
            img = cv2.remap(
                self.atlas.levels[lv],
                col * s,
                row * s,
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            out += wgt * img.astype(np.float32)
        out[~hit] = 0
        return out

    def render(
        self,
        rotation_wc: NDArray[np.float64],
        center_w: NDArray[np.float64],
        frame_index: int,
        cast: dict[str, NDArray[np.float32] | NDArray[np.int32]] | None = None,
    ) -> NDArray[np.uint8]:
        """Render one raw image.

        Args:
            rotation_wc: ``(3, 3)`` rotation camera (optical) → world.
            center_w: ``(3,)`` camera centre, world frame, metres.
            frame_index: index of the frame (selects the noise stream; same index, same noise).
            cast: a :meth:`cast` of this pose to reuse (e.g. shared with :meth:`optical_depth`).

        Returns:
            ``(H, W)`` uint8 grey image.
        """
        img = self.render_clean(rotation_wc, center_w, cast)
        st = self.settings
        if st.blur_sigma_px > 0:
            img = np.asarray(cv2.GaussianBlur(img, (0, 0), st.blur_sigma_px), dtype=np.float32)
        if st.noise_sigma > 0:
            rng = np.random.default_rng(np.random.SeedSequence([st.seed, 2, frame_index]))
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(st.noise_sigma)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
