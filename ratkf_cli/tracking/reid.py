"""Re-identification of lost KLT tracks (``--reidentify N``, issue 25).

A KLT track ends at the first image its optical flow fails in (a blur, a specular
highlight, a forward-backward disagreement, a short occlusion), although the corner is
often detected again a few images later. With ``N > 0`` the tracker keeps such a track for
``N`` images instead of ending it: its ORB descriptor (taken at its last position in the
image it was last seen in), that position, its first sighting and the two images' poses.
Each image's candidate corners (the replenishment's ``goodFeaturesToTrack`` corners, before
any starts a new track) are matched against the kept tracks:

1. **Epipolar gate** (:func:`~ratkf_cli.tracking.epipolar.epipolar_gate`, the descriptor
   tracker's, with the pose covariance): the candidate must lie on the epipolar line of the
   track's last sighting and on that of its first one (the longer baseline: together they
   predict the point), and triangulate in front of the cameras.
2. **Descriptor**: the ORB Hamming distance to the kept descriptor at most
   :data:`MAX_HAMMING`, and below :data:`RATIO` times the second closest allowed candidate's
   (Lowe's ratio test); a candidate claimed by several tracks goes to the closest.
3. **Patch**: pyramidal Lucas-Kanade from the image the track was last seen in, started at
   the candidate, must converge within :data:`MAX_REFINE_SHIFT_PX` of it and pass the same
   forward-backward check as tracking. The track continues from the refined position, the
   same texture point as before (a detected corner is only pixel-accurate).

A re-identified track keeps its id: it is reported again (``is_new`` False) and the filter
bank updates the same landmark, whose own innovation gate then checks the sighting against
the landmark's prediction. A track not matched within ``N`` images is reported in
``lost_ids`` then (``N`` images after its last sighting), so the filter bank retires it
then and ``/retired`` still carries each landmark once, when its track has ended.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import cv2
import numpy as np
from numpy.typing import NDArray

from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.tracking.epipolar import epipolar_gate, in_front
from ratkf_cli.tracking.matching import closest_claims, ratio_matches

__all__ = ["MAX_HAMMING", "RATIO", "LostTracks"]

#: Largest ORB Hamming distance (of 256 bits) of a re-identification.
MAX_HAMMING = 64
#: Lowe's ratio: the best candidate's distance below this fraction of the second's.
RATIO = 0.8
#: ORB patch side, px; descriptors need ``EDGE_PX`` px of image around the point.
PATCH_PX = 31
EDGE_PX = PATCH_PX // 2 + 2
#: Largest move (px) of the Lucas-Kanade refinement away from the matched corner.
MAX_REFINE_SHIFT_PX = 2.0

#: ``(image a, image b, (N, 2) px in a, (N, 2) guesses in b) -> (good (N,), px in b)``.
LucasKanade = Callable[
    [NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32], NDArray[np.float32]],
    tuple[NDArray[np.bool_], NDArray[np.float32]],
]


@dataclass(slots=True)
class KeptTracks:
    """Rows of tracks (live or lost): ids, raw px of the last sighting, its undistorted px,
    the image index it was in, the first sighting's image index and undistorted px, tails.

    Attributes:
        ids: ``(T,)`` uint64.
        raw: ``(T, 2)`` float32 raw px.
        und: ``(T, 2)`` float64 undistorted px.
        frame: ``(T,)`` int64 image index of the last sighting.
        first_frame: ``(T,)`` int64 image index of the first sighting.
        first_und: ``(T, 2)`` float64 undistorted px of the first sighting.
        tails: ``(T, K, 2)`` float32 recent raw px.
    """

    ids: NDArray[np.uint64]
    raw: NDArray[np.float32]
    und: NDArray[np.float64]
    frame: NDArray[np.int64]
    first_frame: NDArray[np.int64]
    first_und: NDArray[np.float64]
    tails: NDArray[np.float32]

    def take(self, rows: NDArray[np.intp] | NDArray[np.bool_]) -> KeptTracks:
        """The rows ``rows`` (indices or a mask)."""
        return KeptTracks(*(getattr(self, f.name)[rows] for f in fields(self)))

    @staticmethod
    def concat(a: KeptTracks, b: KeptTracks) -> KeptTracks:
        """``a``'s rows, then ``b``'s."""
        return KeptTracks(
            *(np.concatenate([getattr(a, f.name), getattr(b, f.name)]) for f in fields(a))
        )


class LostTracks:
    """Lost KLT tracks kept ``images`` images to be matched again (see the module).

    Args:
        camera: the camera model (its ``K`` for the epipolar gate).
        images: images a lost track is kept for (``--reidentify``).
        sigma_px: pixel noise of a sighting in the gate, px.
        chi2: the gate on the squared line distance over its variance.
        lk: the tracker's Lucas-Kanade with its forward-backward check, started at a
            guess (:data:`LucasKanade`).
    """

    def __init__(
        self, camera: CameraModel, images: int, sigma_px: float, chi2: float, lk: LucasKanade
    ) -> None:
        self.camera = camera
        self.images = images
        self.sigma_px = sigma_px
        self.chi2 = chi2
        self._lk = lk
        self._orb = cv2.ORB.create(nlevels=1, edgeThreshold=EDGE_PX - 1, patchSize=PATCH_PX)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.kept: KeptTracks | None = None
        self._desc = np.zeros((0, 32), dtype=np.uint8)
        self.grays: dict[int, NDArray[np.uint8]] = {}

    def __len__(self) -> int:
        return 0 if self.kept is None else int(self.kept.ids.shape[0])

    def describable(self, raw: NDArray[np.float32], shape: tuple[int, int]) -> NDArray[np.bool_]:
        """``(N,)`` whether an ORB descriptor can be taken at each raw pixel."""
        h, w = shape
        return (
            (raw[:, 0] >= EDGE_PX)
            & (raw[:, 0] < w - EDGE_PX)
            & (raw[:, 1] >= EDGE_PX)
            & (raw[:, 1] < h - EDGE_PX)
        )

    def describe(self, gray: NDArray[np.uint8], raw: NDArray[np.float32]) -> NDArray[np.uint8]:
        """``(N, 32)`` ORB descriptors at ``(N, 2)`` raw pixels (all :meth:`describable`)."""
        if raw.shape[0] == 0:
            return np.zeros((0, 32), dtype=np.uint8)
        kps = cv2.KeyPoint.convert(raw.astype(np.float64).tolist(), size=float(PATCH_PX))
        out, desc = self._orb.compute(gray, kps)
        if desc is None or len(out) != raw.shape[0]:  # cannot happen inside the edge
            raise RuntimeError("ORB dropped a keypoint inside its edge")
        return np.asarray(desc, dtype=np.uint8)

    def keep(self, tracks: KeptTracks, gray: NDArray[np.uint8]) -> NDArray[np.uint64]:
        """Keep lost ``tracks`` (last seen in ``gray``); the ids of those that cannot be
        described (too near the border), which are lost now."""
        ok = self.describable(tracks.raw, gray.shape[:2])
        if ok.any():
            kept = tracks.take(ok)
            desc = self.describe(gray, kept.raw)
            self.grays[int(kept.frame[0])] = gray
            self.kept = kept if self.kept is None else KeptTracks.concat(self.kept, kept)
            self._desc = np.concatenate([self._desc, desc])
        return tracks.ids[~ok]

    def expire(self, frame: int) -> NDArray[np.uint64]:
        """Drop the tracks last seen more than ``images`` images before ``frame``; their ids."""
        if self.kept is None:
            return np.zeros(0, dtype=np.uint64)
        old = frame - self.kept.frame > self.images
        lost = self.kept.ids[old]
        if old.any():
            self._remove(old)
        live = set(self.kept.frame.tolist())
        for f in [f for f in self.grays if f not in live]:
            del self.grays[f]
        return lost

    def _remove(self, rows: NDArray[np.bool_]) -> None:
        assert self.kept is not None
        self.kept = self.kept.take(~rows)
        self._desc = self._desc[~rows]

    def match(
        self,
        gray: NDArray[np.uint8],
        poses: dict[int, CameraPose],
        frame: int,
        cand_raw: NDArray[np.float32],
        limit: int,
    ) -> tuple[KeptTracks, NDArray[np.float32], NDArray[np.intp]]:
        """Re-identify at most ``limit`` kept tracks among ``(N, 2)`` candidate corners of
        image ``frame`` (poses by image index in ``poses``).

        Returns:
            The re-identified tracks (removed from the kept ones), their refined raw px
            ``(R, 2)`` in this image, and the candidate rows they used ``(R,)``.
        """
        none = np.zeros(0, dtype=np.intp)
        pose = poses.get(frame)
        if self.kept is None or pose is None:
            return _no_tracks(), cand_raw[:0], none
        k = self.kept
        empty = (k.take(none), cand_raw[:0], none)
        if not len(self) or cand_raw.shape[0] == 0:
            return empty
        posed = np.array([int(f) in poses for f in k.frame]) & np.array(
            [int(f) in poses for f in k.first_frame]
        )
        ok_cand = self.describable(cand_raw, gray.shape[:2])
        rows_t, rows_c = np.flatnonzero(posed), np.flatnonzero(ok_cand)
        if rows_t.size == 0 or rows_c.size == 0:
            return empty
        cand_und = self.camera.undistort_pixels(cand_raw[rows_c].astype(np.float64))
        allowed = self._gate(poses, pose, k.take(rows_t), cand_und)
        hit_c = allowed.any(axis=0)
        if not hit_c.any():
            return empty
        allowed, rows_c, cand_und = allowed[:, hit_c], rows_c[hit_c], cand_und[hit_c]
        t, c, d = ratio_matches(
            self._matcher, self._desc[rows_t], self.describe(gray, cand_raw[rows_c]),
            allowed, MAX_HAMMING, RATIO,
        )  # fmt: skip
        t, c = closest_claims(t, c, d)
        if t.size:
            t_front = k.take(rows_t[t])
            front = np.ones(t.size, dtype=bool)
            lines = ((t_front.frame, t_front.und), (t_front.first_frame, t_front.first_und))
            for seen_in, px in lines:
                frames = sorted(set(seen_in.tolist()))
                index = np.searchsorted(frames, seen_in)
                front &= in_front([poses[f] for f in frames], index, pose, self.camera.K,
                                  px, cand_und[c])  # fmt: skip
            t, c = t[front], c[front]
        rows, refined, used = self._refine(gray, rows_t[t], rows_c[c], cand_raw)
        rows, refined, used = rows[:limit], refined[:limit], used[:limit]
        if not rows.size:
            return empty
        found = np.zeros(len(self), dtype=bool)
        found[rows] = True
        out = k.take(rows)
        self._remove(found)
        return out, refined, used

    def _gate(
        self,
        poses: dict[int, CameraPose],
        pose: CameraPose,
        k: KeptTracks,
        cand_und: NDArray[np.float64],
    ) -> NDArray[np.bool_]:
        """``(T, N)`` candidates on both epipolar lines of each track."""
        allowed = np.ones((k.ids.shape[0], cand_und.shape[0]), dtype=bool)
        sig_t = np.full(k.ids.shape[0], self.sigma_px)
        sig_c = np.full(cand_und.shape[0], self.sigma_px)
        for n, (seen_in, px) in enumerate(((k.frame, k.und), (k.first_frame, k.first_und))):
            use = np.ones(seen_in.shape[0], dtype=bool) if n == 0 else k.first_frame != k.frame
            rows = np.flatnonzero(use)
            if not rows.size:
                continue
            frames = sorted(set(seen_in[rows].tolist()))
            index = np.searchsorted(frames, seen_in[rows])
            allowed[rows] &= epipolar_gate([poses[f] for f in frames], index, pose,
                                           self.camera.K, px[rows], cand_und, sig_t[rows],
                                           sig_c, self.chi2)  # fmt: skip
        return allowed

    def _refine(
        self,
        gray: NDArray[np.uint8],
        rows: NDArray[np.intp],
        cand: NDArray[np.intp],
        cand_raw: NDArray[np.float32],
    ) -> tuple[NDArray[np.intp], NDArray[np.float32], NDArray[np.intp]]:
        """Lucas-Kanade from each track's last image, started at its matched candidate:
        the rows that pass, their refined raw px and their candidates."""
        assert self.kept is not None
        keep_rows, keep_px, keep_c = [], [], []
        for f in sorted(set(self.kept.frame[rows].tolist())):
            sel = np.flatnonzero(self.kept.frame[rows] == f)
            src = self.kept.raw[rows[sel]]
            guess = cand_raw[cand[sel]]
            good, px = self._lk(self.grays[f], gray, src, guess)
            good &= np.linalg.norm(px - guess, axis=1) <= MAX_REFINE_SHIFT_PX
            keep_rows.append(rows[sel[good]])
            keep_px.append(px[good])
            keep_c.append(cand[sel[good]])
        if not keep_rows:
            return rows[:0], cand_raw[:0], cand[:0]
        return np.concatenate(keep_rows), np.concatenate(keep_px), np.concatenate(keep_c)


def _no_tracks() -> KeptTracks:
    """No rows."""
    return KeptTracks(
        ids=np.zeros(0, dtype=np.uint64),
        raw=np.zeros((0, 2), dtype=np.float32),
        und=np.zeros((0, 2)),
        frame=np.zeros(0, dtype=np.int64),
        first_frame=np.zeros(0, dtype=np.int64),
        first_und=np.zeros((0, 2)),
        tails=np.zeros((0, 0, 2), dtype=np.float32),
    )
