"""Streaming statistics of a run for its health verdict, in bounded memory.

:class:`MethodStats` takes one method's updates image by image; :class:`TrackStats`
counts track lengths. Memory: a fixed NIS histogram, and a few bytes per landmark (the
same order as the filter bank itself).
"""

from __future__ import annotations

import math
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.records import FLAG_NEGATIVE_DEPTH, UpdateBatch
from ratkf_cli.estimation.shared import content_key, shared
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.health.verdict import (
    CHI2_2_Q99,
    COMMON_SHIFT_MIN_IMAGES,
    COMMON_SHIFT_MIN_UPDATES,
    MethodFacts,
)

__all__ = ["MethodStats", "TrackStats", "explained_shift_variance"]

#: NIS histogram: log-spaced bin edges from 1e-6 to 1e6 (1,200 bins, 1 % wide)
_NIS_EDGES = np.logspace(-6.0, 6.0, 1201)


_ScalarT = TypeVar("_ScalarT", bound=np.generic)


class _GrowingArray(Generic[_ScalarT]):
    """A 1-D array indexed by track id that grows as ids grow (track ids are dense)."""

    def __init__(self, dtype: type[_ScalarT], fill: float) -> None:
        self.fill = fill
        self.values: NDArray[_ScalarT] = np.full(1024, fill, dtype=dtype)

    def ensure(self, max_id: int) -> None:
        if max_id < self.values.size:
            return
        size = max(max_id + 1, 2 * self.values.size)
        grown = np.full(size, self.fill, dtype=self.values.dtype)
        grown[: self.values.size] = self.values
        self.values = grown


def explained_shift_variance(pose: CameraPose, focal_px: float, inverse_depth: float) -> float:
    """Variance per pixel axis of the common image shift the pose covariance predicts, px².

    A world-frame pose perturbation ``(δt, δθ)`` (about ``pose.pivot_w``) moves the camera
    by ``δt + δθ × (t − pivot)`` and turns it by ``δθ``. Near the principal point, a
    camera-frame translation ``(δx, δy)`` shifts a point at depth ``d`` by ``f δ / d``
    and a turn about the camera's ``x`` or ``y`` axis shifts every point by ``f δθ``; the
    turn about the optical axis and the motion along it do not move the image's mean.

    Args:
        pose: the camera pose and its ``(6, 6)`` covariance (``None``: no pose noise).
        focal_px: focal length, px.
        inverse_depth: mean ``1 / depth`` of the observed points, 1/m.

    Returns:
        The mean of the ``u`` and ``v`` variances, px².
    """
    if pose.covariance is None:
        return 0.0
    key = content_key(pose.rotation_wc, pose.center_w, pose.pivot_w, pose.covariance)
    cov_c = shared("camera-pose-covariance", key, lambda: _camera_pose_covariance(pose))
    f, w = focal_px, inverse_depth
    Ju = -f * np.array([w, 0.0, 0.0, 0.0, 1.0, 0.0])
    Jv = f * np.array([0.0, -w, 0.0, 1.0, 0.0, 0.0])
    return float(0.5 * (Ju @ cov_c @ Ju + Jv @ cov_c @ Jv))


def _camera_pose_covariance(pose: CameraPose) -> NDArray[np.float64]:
    """``(6, 6)`` covariance of the camera-frame pose perturbation ``(δt, δθ)``."""
    assert pose.covariance is not None
    Rt = pose.rotation_wc.T
    a = pose.center_w - pose.pivot_w
    skew_a = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    G = np.zeros((6, 6))
    G[:3, :3], G[:3, 3:], G[3:, 3:] = Rt, -Rt @ skew_a, Rt
    cov_c: NDArray[np.float64] = G @ pose.covariance @ G.T
    return cov_c


class MethodStats:
    """One method's update statistics over a run (see :class:`MethodFacts`)."""

    def __init__(self) -> None:
        self.updates = 0
        self.rejected = 0
        self.nis_counts = np.zeros(_NIS_EDGES.size + 1, dtype=np.int64)
        self.nis_above_q99 = 0
        self.shift_images = 0
        self.shift_excess_px2 = 0.0
        self.shift_explained_px2 = 0.0
        self._last_ratio = _GrowingArray(np.float32, math.nan)
        self._behind = _GrowingArray(np.bool_, False)

    def add(self, batch: UpdateBatch, pose: CameraPose, focal_px: float) -> None:
        """Take one image's updates.

        Args:
            batch: the image's updates (applied ones have ``r > 0``).
            pose: the camera pose used (its covariance is the declared pose noise).
            focal_px: focal length of the camera, px.
        """
        n = batch.r.size
        if n == 0:
            return
        applied = batch.r > 0.0  # as the run summary counts them (gated updates have r = 0)
        n_applied = int(np.count_nonzero(applied))
        self.updates += n_applied
        self.rejected += n - n_applied
        ids = batch.landmark_ids.astype(np.int64)
        top = int(ids.max())
        self._behind.ensure(top)
        self._last_ratio.ensure(top)
        behind = (batch.flags & FLAG_NEGATIVE_DEPTH) != 0
        if behind.any():
            self._behind.values[ids[behind]] = True
        if n_applied == 0:
            return
        every = n_applied == n  # all applied (the usual case): no row selection

        def rows(values: NDArray[np.float64]) -> NDArray[np.float64]:
            return values if every else values[applied]

        nis = rows(batch.nis)
        self.nis_counts += np.bincount(
            np.searchsorted(_NIS_EDGES, nis), minlength=self.nis_counts.size
        )
        self.nis_above_q99 += int(np.count_nonzero(nis > CHI2_2_Q99))
        depth = np.abs(rows(batch.depth_after))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(depth > 0, rows(batch.sigma_depth) / depth, np.inf)
        self._last_ratio.values[ids if every else ids[applied]] = ratio
        if n_applied >= COMMON_SHIFT_MIN_UPDATES:
            d = rows(batch.innovation)
            mean = np.add.reduce(d, axis=0) / n_applied  # d.mean(axis=0), bit for bit
            e2 = float(np.einsum("ij,ij->", d, d)) / n_applied
            # E|mean|² = |common|² + E|ε|²/n: the excess is the common shift's power
            self.shift_excess_px2 += 0.5 * (float(mean @ mean) - e2 / n_applied)
            before = np.abs(rows(batch.depth_before))
            inverse = 1.0 / before[before > 0]
            # the mean of numpy (pairwise sum / count), without its overhead
            inv = float(np.add.reduce(inverse) / inverse.size) if inverse.size else 0.0
            self.shift_explained_px2 += explained_shift_variance(pose, focal_px, inv)
            self.shift_images += 1

    def nis_median(self) -> float:
        """Median NIS of the applied updates (from the histogram, 1 % resolution)."""
        if self.updates == 0:
            return math.nan
        cumulative = np.cumsum(self.nis_counts)
        k = int(np.searchsorted(cumulative, 0.5 * self.updates))
        lo = _NIS_EDGES[max(k - 1, 0)]
        hi = _NIS_EDGES[min(k, _NIS_EDGES.size - 1)]
        return float(math.sqrt(lo * hi))

    def facts(self, landmarks: int, diverged: int) -> MethodFacts:
        """The figures :func:`~ratkf_cli.health.verdict.judge` needs.

        Args:
            landmarks: landmarks created by the method.
            diverged: landmarks the method marked diverged.
        """
        ratios = self._last_ratio.values
        updated = ratios[~np.isnan(ratios)]
        low = float(np.mean(updated > 0.5)) if updated.size else math.nan
        behind = int(np.count_nonzero(self._behind.values))
        shift = explained = math.nan
        if self.shift_images >= COMMON_SHIFT_MIN_IMAGES:
            shift = math.sqrt(max(self.shift_excess_px2, 0.0) / self.shift_images)
            explained = math.sqrt(self.shift_explained_px2 / self.shift_images)
        return MethodFacts(
            updates=self.updates,
            rejected=self.rejected,
            nis_median=self.nis_median(),
            nis_tail=self.nis_above_q99 / self.updates if self.updates else 0.0,
            landmarks=landmarks,
            bad_landmarks=max(diverged, behind),
            low_parallax=low,
            common_shift_px=shift,
            explained_shift_px=explained if math.isfinite(explained) else 0.0,
        )


class TrackStats:
    """Images per track id over a run."""

    def __init__(self) -> None:
        self._lengths = _GrowingArray(np.uint32, 0)
        self._top = -1

    def add(self, ids: NDArray[np.uint64]) -> None:
        """Count one image's tracked ids (``(M,)`` uint64, unique)."""
        if ids.size == 0:
            return
        rows = ids.astype(np.int64)
        top = int(rows.max())
        self._lengths.ensure(top)
        self._top = max(self._top, top)
        self._lengths.values[rows] += 1

    def median_length(self) -> float:
        """Median images per track (``nan`` when no track was seen)."""
        lengths = self._lengths.values[: self._top + 1]
        seen = lengths[lengths > 0]
        return float(np.median(seen)) if seen.size else math.nan
