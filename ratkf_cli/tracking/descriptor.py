"""Descriptor tracks (ORB or SIFT) that survive large motion between images.

Each image: keypoints and descriptors are detected; every live track (seen in one of the
last ``max_gap_images + 1`` images) is matched to the keypoints its epipolar gates allow
(:func:`ratkf_cli.tracking.epipolar.epipolar_gate`, from the camera poses and their
covariance: the line of its latest sighting and the line of its first, whose longer baseline
pins the match along the first line; both in front of the cameras), with Lowe's ratio test
among the allowed keypoints and an absolute descriptor distance limit (ORB: 4 pyramid
levels, scale 1.25); a keypoint claimed by several tracks goes to the closest descriptor. A
track not matched in an image is kept (not reported, not lost) for up to ``max_gap_images``
images, so a landmark seen again after a short occlusion or a missed detection continues the
same track; after that it is lost. Unmatched keypoints start new tracks where the
replenishment grid is sparse, strongest first, up to ``max_features`` sightings per image. A
track's descriptor is the one of its latest sighting.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.tracking.epipolar import epipolar_gate, in_front
from ratkf_cli.tracking.klt import TrackerParams, TrackFrame
from ratkf_cli.tracking.matching import closest_claims, ratio_matches

__all__ = ["DESCRIPTORS", "DescriptorTracker"]

#: Descriptor kinds: (OpenCV norm, largest accepted descriptor distance, keypoint size of a
#: base-scale keypoint in px used to scale the keypoint noise).
DESCRIPTORS = {
    "orb": (cv2.NORM_HAMMING, 100.0, 31.0),
    "sift": (cv2.NORM_L2, 350.0, 4.0),
}


#: Keypoints detected per image, per track kept (``--max-features``): the candidates of the
#: matches and of the new tracks.
KEYPOINTS_PER_TRACK = 6


class DescriptorTracker:
    """ORB or SIFT tracks gated by the camera poses; one instance per camera stream.

    Args:
        camera: the camera model (undistortion and the camera matrix of the gate).
        params: tracker settings (``kind`` ``orb`` or ``sift``).
    """

    def __init__(self, camera: CameraModel, params: TrackerParams | None = None) -> None:
        self.camera = camera
        self.params = params or TrackerParams(kind="orb")
        p = self.params
        if p.kind not in DESCRIPTORS:
            raise ValueError(f"DescriptorTracker needs kind orb or sift, got {p.kind!r}")
        self._norm, self._max_distance, self._base_size = DESCRIPTORS[p.kind]
        n_detect = max(1000, KEYPOINTS_PER_TRACK * p.max_features)
        self._detector = (
            cv2.ORB.create(nfeatures=n_detect, scaleFactor=1.25, nlevels=4, edgeThreshold=15)
            if p.kind == "orb"
            else cv2.SIFT.create(nfeatures=n_detect)
        )
        self._matcher = cv2.BFMatcher(self._norm)
        self._frame = -1
        self._poses: dict[int, CameraPose] = {}
        self._ids = np.zeros(0, dtype=np.uint64)
        self._desc: NDArray | None = None
        self._raw = np.zeros((0, 2), dtype=np.float32)
        self._und = np.zeros((0, 2), dtype=np.float64)
        self._sigma = np.zeros(0, dtype=np.float64)
        self._last = np.zeros(0, dtype=np.int64)
        # the first sighting of each track: a second epipolar line (the longest baseline)
        self._first = np.zeros(0, dtype=np.int64)
        self._first_und = np.zeros((0, 2), dtype=np.float64)
        self._first_sigma = np.zeros(0, dtype=np.float64)
        self._tails = np.full((0, p.tail_length, 2), np.nan, dtype=np.float32)
        self._next_id = 0

    def track(self, gray: NDArray[np.uint8], pose: CameraPose | None = None) -> TrackFrame:
        """Match the live tracks into ``gray`` and start new ones where the grid is sparse.

        Args:
            gray: ``(H, W)`` uint8 image of the camera's size.
            pose: the camera pose of this image (the epipolar gate); ``None`` matches by
                descriptor alone.

        Returns:
            The tracks seen in this image, new ones flagged; ``lost_ids`` are the tracks
            unseen for more than ``max_gap_images`` images.
        """
        self._frame += 1
        frame = self._frame
        if pose is not None:
            self._poses[frame] = pose
        raw, und, sigma, desc, response = self._detect(gray)
        matched_track, matched_kp = self._match(pose, und, sigma, desc)
        seen = np.zeros(self._ids.shape[0], dtype=bool)
        seen[matched_track] = True
        if matched_track.size:
            self._raw[matched_track] = raw[matched_kp]
            self._und[matched_track] = und[matched_kp]
            self._sigma[matched_track] = sigma[matched_kp]
            assert self._desc is not None
            self._desc[matched_track] = desc[matched_kp]
            self._last[matched_track] = frame
            tails = np.roll(self._tails[matched_track], -1, axis=1)
            tails[:, -1] = raw[matched_kp]
            self._tails[matched_track] = tails
        free = np.ones(raw.shape[0], dtype=bool)
        free[matched_kp] = False
        new = self._new_tracks(gray.shape[:2], raw, free, response, self._raw[seen])
        lost = self._expire(frame)
        if new.size:
            self._add(frame, raw[new], und[new], sigma[new], desc[new])
        current = self._last == frame
        n_new = new.size
        is_new = np.zeros(int(current.sum()), dtype=bool)
        if n_new:
            is_new[-n_new:] = True  # new tracks are appended last
        used = set(self._first.tolist()) | set(self._last.tolist())
        for old in [f for f in self._poses if f not in used]:
            del self._poses[old]
        return TrackFrame(
            ids=self._ids[current].copy(),
            raw_px=self._raw[current].copy(),
            undistorted_px=self._und[current].copy(),
            is_new=is_new,
            tails_px=self._tails[current].copy(),
            lost_ids=lost,
        )

    # -- detection ------------------------------------------------------------------------
    def _detect(
        self, gray: NDArray[np.uint8]
    ) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.float64], NDArray, NDArray]:
        """Keypoints inside the border: raw px, undistorted px, noise (px), descriptors,
        responses."""
        h, w = gray.shape[:2]
        m = self.params.border_px
        mask = np.zeros((h, w), dtype=np.uint8)
        mask[m : h - m, m : w - m] = 255
        kps, desc = self._detector.detectAndCompute(gray, mask)
        if desc is None or not kps:
            empty = np.zeros((0, 2))
            width = self._detector.descriptorSize()
            dtype = np.uint8 if self._norm == cv2.NORM_HAMMING else np.float32
            return (
                empty.astype(np.float32),
                empty,
                np.zeros(0),
                np.zeros((0, width), dtype=dtype),
                np.zeros(0),
            )
        raw = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2)
        size = np.array([k.size for k in kps], dtype=np.float64)
        response = np.array([k.response for k in kps], dtype=np.float64)
        sigma = self.params.keypoint_sigma_px * np.maximum(1.0, size / self._base_size)
        und = self.camera.undistort_pixels(raw.astype(np.float64))
        return raw, und, sigma, desc, response

    # -- matching -------------------------------------------------------------------------
    def _match(
        self,
        pose: CameraPose | None,
        und: NDArray[np.float64],
        sigma: NDArray[np.float64],
        desc: NDArray,
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """``(track rows, keypoint rows)`` of the accepted matches."""
        p = self.params
        n_tracks, n_kp = self._ids.shape[0], und.shape[0]
        none = np.zeros(0, dtype=np.intp)
        if n_tracks == 0 or n_kp == 0 or self._desc is None:
            return none, none
        allowed = np.ones((n_tracks, n_kp), dtype=bool)
        sightings = (
            (self._last, self._und, self._sigma),
            (self._first, self._first_und, self._first_sigma),
        )
        frames = sorted(
            f for f in set(self._last.tolist()) | set(self._first.tolist()) if f in self._poses
        )
        known = np.zeros(self._frame + 1, dtype=bool)
        index = np.zeros(self._frame + 1, dtype=np.intp)
        known[frames] = True
        index[frames] = np.arange(len(frames))
        poses = [self._poses[f] for f in frames]
        if pose is not None and frames:
            for n, (seen_in, px, px_sigma) in enumerate(sightings):
                # the first sighting is a second line only where it is not the latest
                use = known[seen_in] & ((self._first != self._last) if n else True)
                rows = np.nonzero(use)[0]
                allowed[rows] &= epipolar_gate(
                    poses,
                    index[seen_in[rows]],
                    pose,
                    self.camera.K,
                    px[rows],
                    und,
                    px_sigma[rows],
                    sigma,
                    p.gate_chi2,
                )
        # the two closest allowed keypoints of each track: Lowe's ratio among them
        tracks, kps, d1 = ratio_matches(
            self._matcher, self._desc, desc, allowed, self._max_distance, p.ratio_test
        )
        if not tracks.size:
            return none, none
        # a match on the epipolar lines but behind a camera is no match
        front = np.ones(tracks.shape[0], dtype=bool)
        if pose is not None and frames:
            for seen_in, px, _ in sightings:
                sel = known[seen_in[tracks]]
                front[sel] &= in_front(
                    poses,
                    index[seen_in[tracks[sel]]],
                    pose,
                    self.camera.K,
                    px[tracks[sel]],
                    und[kps[sel]],
                )
        tracks, kps, d1 = tracks[front], kps[front], d1[front]
        # a keypoint claimed by several tracks goes to the closest descriptor
        return closest_claims(tracks, kps, d1)

    # -- track bookkeeping ----------------------------------------------------------------
    def _new_tracks(
        self,
        shape: tuple[int, int],
        raw: NDArray[np.float32],
        free: NDArray[np.bool_],
        response: NDArray[np.float64],
        seen_px: NDArray[np.float32],
    ) -> NDArray[np.intp]:
        """Rows of unmatched keypoints that start tracks: at most one per
        ``min_distance_px`` cell, none next to a cell of this image's sightings; strongest
        first within a grid quota per replenishment cell, then the strongest of the rest."""
        p = self.params
        need = p.max_features - seen_px.shape[0]
        if need <= 0 or not free.any():
            return np.zeros(0, dtype=np.intp)
        h, w = shape
        d = max(1, p.min_distance_px)
        gw, gh = -(-w // d) + 2, -(-h // d) + 2
        occupied = np.zeros((gh, gw), dtype=bool)
        if seen_px.size:
            sx = (seen_px[:, 0] // d).astype(np.intp) + 1
            sy = (seen_px[:, 1] // d).astype(np.intp) + 1
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    occupied[np.clip(sy + dy, 0, gh - 1), np.clip(sx + dx, 0, gw - 1)] = True
        cand = np.nonzero(free)[0]
        cx = np.clip((raw[cand, 0] // d).astype(np.intp) + 1, 0, gw - 1)
        cy = np.clip((raw[cand, 1] // d).astype(np.intp) + 1, 0, gh - 1)
        keep = ~occupied[cy, cx]
        cand, fine = cand[keep], (cy * gw + cx)[keep]
        strongest = np.argsort(-response[cand], kind="stable")
        cand, fine = cand[strongest], fine[strongest]
        _, first = np.unique(fine, return_index=True)  # the strongest of each fine cell
        cand = cand[np.sort(first)]
        n_cells = p.grid_cols * p.grid_rows
        quota = max(1, -(-p.max_features // n_cells))
        col = np.clip((raw[cand, 0] * p.grid_cols / w).astype(np.intp), 0, p.grid_cols - 1)
        row = np.clip((raw[cand, 1] * p.grid_rows / h).astype(np.intp), 0, p.grid_rows - 1)
        cells = row * p.grid_cols + col
        if seen_px.size:
            scol = np.clip((seen_px[:, 0] * p.grid_cols / w).astype(np.intp), 0, p.grid_cols - 1)
            srow = np.clip((seen_px[:, 1] * p.grid_rows / h).astype(np.intp), 0, p.grid_rows - 1)
            existing = np.bincount(srow * p.grid_cols + scol, minlength=n_cells)
        else:
            existing = np.zeros(n_cells, dtype=np.intp)
        order = np.argsort(cells, kind="stable")  # rank within its cell, strongest first
        starts = np.searchsorted(cells[order], cells[order], side="left")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.shape[0]) - starts
        capped = rank < np.maximum(quota - existing[cells], 0)
        ranked = np.concatenate([cand[capped], cand[~capped]])
        return ranked[:need]

    def _expire(self, frame: int) -> NDArray[np.uint64]:
        """Drop the tracks unseen for more than ``max_gap_images`` images; their ids."""
        keep = frame - self._last <= self.params.max_gap_images
        lost = self._ids[~keep].copy()
        if lost.size:
            self._ids = self._ids[keep]
            assert self._desc is not None
            self._desc = self._desc[keep]
            self._raw = self._raw[keep]
            self._und = self._und[keep]
            self._sigma = self._sigma[keep]
            self._last = self._last[keep]
            self._first = self._first[keep]
            self._first_und = self._first_und[keep]
            self._first_sigma = self._first_sigma[keep]
            self._tails = self._tails[keep]
        return lost

    def _add(
        self,
        frame: int,
        raw: NDArray[np.float32],
        und: NDArray[np.float64],
        sigma: NDArray[np.float64],
        desc: NDArray,
    ) -> None:
        n = raw.shape[0]
        ids = np.arange(self._next_id, self._next_id + n, dtype=np.uint64)
        self._next_id += n
        tails = np.full((n, self.params.tail_length, 2), np.nan, dtype=np.float32)
        tails[:, -1] = raw
        self._ids = np.concatenate([self._ids, ids])
        self._desc = desc.copy() if self._desc is None else np.concatenate([self._desc, desc])
        self._raw = np.concatenate([self._raw, raw])
        self._und = np.concatenate([self._und, und])
        self._sigma = np.concatenate([self._sigma, sigma])
        self._last = np.concatenate([self._last, np.full(n, frame, dtype=np.int64)])
        self._first = np.concatenate([self._first, np.full(n, frame, dtype=np.int64)])
        self._first_und = np.concatenate([self._first_und, und])
        self._first_sigma = np.concatenate([self._first_sigma, sigma])
        self._tails = np.concatenate([self._tails, tails])
