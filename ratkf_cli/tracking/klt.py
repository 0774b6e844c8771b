"""Pyramidal Lucas-Kanade tracking with a forward-backward check and grid replenishment."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import ConfigError
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.tracking.reid import KeptTracks, LostTracks

if TYPE_CHECKING:
    from cv2.typing import MatLike

__all__ = ["TRACKER_KINDS", "FeatureTracker", "TrackFrame", "TrackerParams"]

#: ``--tracker`` choices: KLT, descriptor tracks (ORB, SIFT), or chosen by the frame rate.
TRACKER_KINDS = ("auto", "klt", "orb", "sift")

#: :attr:`TrackFrame.misfit` is a track's KLT patch error over this quantile of the patch
#: errors of the tracks of the same image.
MISFIT_QUANTILE = 0.9


@dataclass(frozen=True, slots=True)
class TrackerParams:
    """Tracker settings.

    Attributes:
        max_features: tracks kept at most (``--max-features``).
        grid_cols: replenishment grid columns.
        grid_rows: replenishment grid rows.
        win_size_px: KLT window side, pixels.
        pyramid_levels: KLT pyramid levels above the base image.
        fb_threshold_px: largest forward-backward error accepted, pixels.
        min_distance_px: smallest distance between a new corner and any track, pixels.
        quality_level: ``goodFeaturesToTrack`` quality relative to the best corner.
        border_px: tracks closer than this to the image border are dropped, pixels.
        tail_length: raw pixels kept per track for the overlay tails.
        kind: ``klt``, ``orb``, ``sift`` or ``auto`` (``--tracker``; see
            :func:`ratkf_cli.tracking.choose_tracker`).
        ratio_test: descriptor tracks: a match is kept when its descriptor distance is
            below this fraction of the second best allowed keypoint's (Lowe's ratio).
        max_gap_images: descriptor tracks: images a track may go unseen and still be
            matched again (the same landmark); then it is lost.
        gate_chi2: descriptor tracks: epipolar gate on the squared point-to-line distance
            over its variance (one degree of freedom; 9 = 3 sigma).
        keypoint_sigma_px: descriptor tracks: pixel noise of a base-scale keypoint, px
            (scaled with the keypoint size).
        reidentify_images: KLT: images a lost track is kept for and matched again when
            its corner is detected again (``--reidentify``; :mod:`ratkf_cli.tracking.reid`);
            0: a track ends at the first image its flow fails in.
    """

    max_features: int = 300
    grid_cols: int = 8
    grid_rows: int = 6
    win_size_px: int = 21
    pyramid_levels: int = 3
    fb_threshold_px: float = 1.0
    min_distance_px: int = 10
    quality_level: float = 0.01
    border_px: int = 4
    tail_length: int = 10
    kind: str = "auto"
    ratio_test: float = 0.9
    max_gap_images: int = 5
    gate_chi2: float = 9.0
    keypoint_sigma_px: float = 1.0
    reidentify_images: int = 0

    def __post_init__(self) -> None:
        if self.kind not in TRACKER_KINDS:
            raise ConfigError(
                f"--tracker must be one of {', '.join(TRACKER_KINDS)}, got {self.kind!r}"
            )
        if not 0 < self.ratio_test <= 1:
            raise ConfigError(f"ratio test must be in (0, 1], got {self.ratio_test!r}")
        if self.max_gap_images < 0:
            raise ConfigError(f"max gap must be >= 0 images, got {self.max_gap_images!r}")
        if not (self.gate_chi2 > 0 and self.keypoint_sigma_px > 0):
            raise ConfigError(
                f"epipolar gate {self.gate_chi2!r} and keypoint sigma "
                f"{self.keypoint_sigma_px!r} must be > 0"
            )
        if self.reidentify_images < 0:
            raise ConfigError(f"--reidentify must be >= 0 images, got {self.reidentify_images!r}")
        if self.max_features < 1:
            raise ConfigError(f"--max-features must be at least 1, got {self.max_features!r}")
        if self.grid_cols < 1 or self.grid_rows < 1:
            raise ConfigError(
                f"tracker grid must be at least 1x1, got {self.grid_cols}x{self.grid_rows}"
            )
        if not self.fb_threshold_px > 0:
            raise ConfigError(
                f"forward-backward threshold must be > 0, got {self.fb_threshold_px!r}"
            )


@dataclass(frozen=True, slots=True, eq=False)
class TrackFrame:
    """Tracks of one image.

    Attributes:
        ids: ``(M,)`` uint64 track ids, unique in the run, increasing with creation.
        raw_px: ``(M, 2)`` float32 raw (distorted) pixel positions.
        undistorted_px: ``(M, 2)`` float64 ideal pinhole pixels (same ``K``).
        is_new: ``(M,)`` bool, True at a track's first sighting.
        tails_px: ``(M, K, 2)`` float32 recent raw positions, oldest first, NaN padded.
        lost_ids: ``(L,)`` uint64 tracks that ended at this image.
        misfit: ``(M,)`` float64 how badly each track's patch matched from the previous
            image: the KLT patch error (mean absolute intensity difference of the window)
            over the :data:`MISFIT_QUANTILE` quantile of those of this image's tracks
            (dimensionless; above 1 for the worst tenth). NaN at a track's first sighting
            and after a re-identification; ``None`` for a tracker without a patch error
            (ORB, SIFT). It feeds the misfit factor of
            :func:`~ratkf_cli.estimation.tails.misfit_factor`.
    """

    ids: NDArray[np.uint64]
    raw_px: NDArray[np.float32]
    undistorted_px: NDArray[np.float64]
    is_new: NDArray[np.bool_]
    tails_px: NDArray[np.float32]
    lost_ids: NDArray[np.uint64]
    misfit: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return int(self.ids.shape[0])


class FeatureTracker:
    """Tracks corners from image to image; one instance per camera stream.

    Args:
        camera: the camera model (image size and distortion for undistortion).
        params: tracker settings.
    """

    def __init__(self, camera: CameraModel, params: TrackerParams | None = None) -> None:
        self.camera = camera
        self.params = params or TrackerParams()
        p = self.params
        self._lk_win = (p.win_size_px, p.win_size_px)
        self._lk_levels = p.pyramid_levels
        self._lk_criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        self._prev: NDArray[np.uint8] | None = None
        self._ids = np.zeros(0, dtype=np.uint64)
        self._pts = np.zeros((0, 2), dtype=np.float32)
        self._tails = np.full((0, p.tail_length, 2), np.nan, dtype=np.float32)
        self._next_id = 0
        # re-identification (``reidentify_images > 0``): each track's first sighting, the
        # poses of the images still referred to, and the lost tracks kept
        self._frame = -1
        self._und = np.zeros((0, 2), dtype=np.float64)
        self._first_frame = np.zeros(0, dtype=np.int64)
        self._first_und = np.zeros((0, 2), dtype=np.float64)
        self._poses: dict[int, CameraPose] = {}
        self._lost: LostTracks | None = None
        if p.reidentify_images > 0:
            self._lost = LostTracks(
                camera, p.reidentify_images, p.keypoint_sigma_px, p.gate_chi2, self._refine_lk
            )

    def track(self, gray: NDArray[np.uint8], pose: CameraPose | None = None) -> TrackFrame:
        """Track the current tracks into ``gray`` and add new ones where the grid is sparse.

        Args:
            gray: ``(H, W)`` uint8 image of the camera's size.
            pose: the camera pose (KLT: only to re-identify lost tracks; the descriptor
                tracker's gate).

        Returns:
            The tracks of this image, new ones flagged; with ``reidentify_images`` a lost
            track is in ``lost_ids`` only once it was not found again within that many
            images, and a track found again keeps its id (``is_new`` False).
        """
        self._frame += 1
        frame = self._frame
        if self._lost is not None and pose is not None:
            self._poses[frame] = pose
        lost = np.zeros(0, dtype=np.uint64)
        flowed = (self._ids[:0], np.zeros(0))  # ids and misfits of the tracks flowed here
        if self._prev is not None and self._pts.shape[0]:
            good, new_pts, err = self._flow(self._prev, gray, self._pts)
            flowed = (self._ids[good], _misfits(err[good]))
            lost = self._ids[~good]
            if self._lost is not None and (frame - 1) in self._poses:
                lost = self._lost.keep(self._rows(~good), self._prev)
            self._ids = self._ids[good]
            self._pts = new_pts[good]
            self._tails = np.roll(self._tails[good], -1, axis=1)
            self._tails[:, -1] = self._pts
            self._first_frame = self._first_frame[good]
            self._first_und = self._first_und[good]
        if self._lost is not None:
            lost = np.concatenate([lost, self._lost.expire(frame)])
        n_old = self._replenish(gray, frame)
        self._prev = gray
        is_new = np.zeros(self._ids.shape[0], dtype=bool)
        is_new[n_old:] = True
        self._und = self.camera.undistort_pixels(self._pts.astype(np.float64))
        if self._lost is not None:
            self._first_und[is_new] = self._und[is_new]
            self._forget_poses()
        return TrackFrame(
            ids=self._ids.copy(),
            raw_px=self._pts.copy(),
            undistorted_px=self._und.copy(),
            is_new=is_new,
            tails_px=self._tails.copy(),
            lost_ids=lost,
            misfit=_by_id(self._ids, *flowed),
        )

    # -- re-identification ----------------------------------------------------------------
    def _rows(self, rows: NDArray[np.bool_]) -> KeptTracks:
        """The tracks ``rows`` as seen in the previous image (the one before this)."""
        n = int(rows.sum())
        return KeptTracks(
            ids=self._ids[rows],
            raw=self._pts[rows],
            und=self._und[rows],
            frame=np.full(n, self._frame - 1, dtype=np.int64),
            first_frame=self._first_frame[rows],
            first_und=self._first_und[rows],
            tails=self._tails[rows],
        )

    def _refine_lk(
        self,
        a: NDArray[np.uint8],
        b: NDArray[np.uint8],
        pts: NDArray[np.float32],
        guess: NDArray[np.float32],
    ) -> tuple[NDArray[np.bool_], NDArray[np.float32]]:
        """Lucas-Kanade of ``(N, 2)`` px from image a to b started at ``guess``, with the
        forward-backward check of tracking."""
        good, new, _ = self._flow(a, b, pts, guess)
        return good, new

    def _revive(self, back: KeptTracks, px: NDArray[np.float32]) -> None:
        """Append re-identified tracks at ``px`` and keep the rows in id order."""
        tails = np.roll(back.tails, -1, axis=1)
        tails[:, -1] = px
        ids = np.concatenate([self._ids, back.ids])
        order = np.argsort(ids, kind="stable")
        self._ids = ids[order]
        self._pts = np.concatenate([self._pts, px])[order]
        self._tails = np.concatenate([self._tails, tails])[order]
        self._first_frame = np.concatenate([self._first_frame, back.first_frame])[order]
        self._first_und = np.concatenate([self._first_und, back.first_und])[order]

    def _forget_poses(self) -> None:
        """Drop the poses and images no track and no kept lost track refers to."""
        used = set(self._first_frame.tolist()) | {self._frame}
        if self._lost is not None and self._lost.kept is not None:
            used |= set(self._lost.kept.frame.tolist())
            used |= set(self._lost.kept.first_frame.tolist())
        for f in [f for f in self._poses if f not in used]:
            del self._poses[f]

    def _lk(self, a: MatLike, b: MatLike, pts: MatLike) -> tuple[MatLike, MatLike, MatLike]:
        """Pyramidal Lucas-Kanade of ``(N, 1, 2)`` float32 pixels ``pts`` from image a to b."""
        return cv2.calcOpticalFlowPyrLK(
            a,
            b,
            pts,
            None,
            winSize=self._lk_win,
            maxLevel=self._lk_levels,
            criteria=self._lk_criteria,
        )

    def _flow(
        self,
        prev: NDArray[np.uint8],
        cur: NDArray[np.uint8],
        pts: NDArray[np.float32],
        guess: NDArray[np.float32] | None = None,
    ) -> tuple[NDArray[np.bool_], NDArray[np.float32], NDArray[np.float64]]:
        """``(good (N,), new (N, 2), patch error (N,))`` of Lucas-Kanade with the
        forward-backward check from ``prev`` to ``cur``."""
        p0 = pts.reshape(-1, 1, 2)
        err1: MatLike | None
        if guess is None:
            p1, st1, err1 = self._lk(prev, cur, p0)
        else:
            p1, st1, err1 = cv2.calcOpticalFlowPyrLK(
                prev, cur, p0, guess.reshape(-1, 1, 2).copy(), winSize=self._lk_win,
                maxLevel=self._lk_levels, criteria=self._lk_criteria,
                flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            )  # fmt: skip
        none = np.full(pts.shape[0], np.nan)
        if p1 is None:
            return np.zeros(pts.shape[0], dtype=bool), pts, none
        p0b, st2, _ = self._lk(cur, prev, p1)
        if p0b is None:
            return np.zeros(pts.shape[0], dtype=bool), pts, none
        fb = np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1)
        new = p1.reshape(-1, 2).astype(np.float32)
        h, w = cur.shape[:2]
        m = self.params.border_px
        inside = (
            (new[:, 0] >= m)
            & (new[:, 0] <= w - 1 - m)
            & (new[:, 1] >= m)
            & (new[:, 1] <= h - 1 - m)
        )
        good = (
            (st1.ravel() == 1)
            & (st2.ravel() == 1)
            & (fb < self.params.fb_threshold_px)
            & inside
            & np.isfinite(new).all(axis=1)
        )
        err = none.copy()
        if err1 is not None:  # OpenCV leaves a failed point's error unset (maybe a NaN)
            err[good] = np.asarray(err1).reshape(-1)[good]
        return good, new, err

    def _cell_index(self, pts: NDArray[np.float32], shape: tuple[int, int]) -> NDArray[np.intp]:
        h, w = shape
        p = self.params
        col = np.clip((pts[:, 0] * p.grid_cols / w).astype(np.intp), 0, p.grid_cols - 1)
        row = np.clip((pts[:, 1] * p.grid_rows / h).astype(np.intp), 0, p.grid_rows - 1)
        return row * p.grid_cols + col

    def _replenish(self, gray: NDArray[np.uint8], frame: int) -> int:
        """Re-identify lost tracks and start new ones; the number of rows before the new."""
        p = self.params
        need = p.max_features - self._ids.shape[0]
        if need <= 0:
            return self._ids.shape[0]
        h, w = gray.shape[:2]
        mask = self._free_mask((h, w))
        corners = cv2.goodFeaturesToTrack(
            gray,
            maxCorners=min(4 * p.max_features, 4096),
            qualityLevel=p.quality_level,
            minDistance=p.min_distance_px,
            mask=mask,
            blockSize=7,
        )
        if corners is None:
            return self._ids.shape[0]
        cand = corners.reshape(-1, 2).astype(np.float32)
        if self._lost is not None and len(self._lost):
            back, px, used = self._lost.match(gray, self._poses, frame, cand, need)
            if used.size:
                self._revive(back, px)
                cand = np.delete(cand, used, axis=0)
                need = p.max_features - self._ids.shape[0]
                if need <= 0:
                    return self._ids.shape[0]
        n_cells = p.grid_cols * p.grid_rows
        quota = max(1, -(-p.max_features // n_cells))
        existing = np.bincount(self._cell_index(self._pts, (h, w)), minlength=n_cells)
        cells = self._cell_index(cand, (h, w))
        # rank of each candidate within its cell, keeping OpenCV's quality order
        order = np.argsort(cells, kind="stable")
        sorted_cells = cells[order]
        starts = np.searchsorted(sorted_cells, sorted_cells, side="left")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.shape[0]) - starts
        keep = rank < np.maximum(quota - existing[cells], 0)
        chosen = cand[keep][:need]
        n_kept = self._ids.shape[0]
        if chosen.shape[0] == 0:
            return n_kept
        new_ids = np.arange(self._next_id, self._next_id + chosen.shape[0], dtype=np.uint64)
        self._next_id += chosen.shape[0]
        tails = np.full((chosen.shape[0], p.tail_length, 2), np.nan, dtype=np.float32)
        tails[:, -1] = chosen
        self._ids = np.concatenate([self._ids, new_ids])
        self._pts = np.concatenate([self._pts, chosen])
        self._tails = np.concatenate([self._tails, tails])
        n = chosen.shape[0]
        self._first_frame = np.concatenate([self._first_frame, np.full(n, frame, np.int64)])
        self._first_und = np.concatenate([self._first_und, np.zeros((n, 2))])
        return n_kept

    def _free_mask(self, shape: tuple[int, int]) -> NDArray[np.uint8]:
        """255 where a new corner may go: inside the border and away from every track."""
        h, w = shape
        p = self.params
        d = max(1, p.min_distance_px)
        gh, gw = -(-h // d), -(-w // d)
        occupied = np.zeros((gh + 2, gw + 2), dtype=bool)
        if self._pts.shape[0]:
            gx = (self._pts[:, 0] // d).astype(np.intp) + 1
            gy = (self._pts[:, 1] // d).astype(np.intp) + 1
            gx = np.clip(gx, 1, gw)
            gy = np.clip(gy, 1, gh)
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    occupied[gy + dy, gx + dx] = True
        free = (~occupied[1:-1, 1:-1]).astype(np.uint8) * 255
        mask = np.repeat(np.repeat(free, d, axis=0), d, axis=1)[:h, :w].copy()
        b = p.border_px + p.win_size_px // 2
        mask[:b] = 0
        mask[-b:] = 0
        mask[:, :b] = 0
        mask[:, -b:] = 0
        return mask


def _misfits(err: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(N,)`` patch errors over their :data:`MISFIT_QUANTILE` quantile (over the largest
    when that is 0, most patches matching exactly; NaN when every error is 0)."""
    finite = err[np.isfinite(err)]
    ref = float(np.quantile(finite, MISFIT_QUANTILE)) if finite.size else 0.0
    if not ref > 0.0 and finite.size:
        ref = float(finite.max())
    if not ref > 0.0:
        return np.full(err.shape[0], np.nan)
    return err / ref


def _by_id(
    ids: NDArray[np.uint64], flowed_ids: NDArray[np.uint64], values: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``(M,)`` the values of ``ids`` among ``flowed_ids``, NaN for the others."""
    out = np.full(ids.shape[0], np.nan)
    if flowed_ids.shape[0] > 1 and not bool((flowed_ids[1:] > flowed_ids[:-1]).all()):
        order = np.argsort(flowed_ids, kind="stable")
        flowed_ids, values = flowed_ids[order], values[order]
    if flowed_ids.shape[0]:
        at = np.minimum(flowed_ids.searchsorted(ids), flowed_ids.shape[0] - 1)
        hit = flowed_ids[at] == ids
        out[hit] = values[at[hit]]
    return out
