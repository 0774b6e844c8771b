"""``--method batch``: the offline reference, not a filter (it uses the future).

A bank with the interface of every filter bank (:func:`~ratkf_cli.estimation.make_filter`)
that keeps every sighting of a live track and, when the track ends (:meth:`mark_lost`),
solves its maximum-likelihood position from all of them at once
(:func:`~ratkf_cli.estimation.offline.solve_landmarks`: DLT start, Levenberg–Marquardt,
covariance = inverse information with the filters' noise model: pixel noise, tracker
drift by age ``σpx² + (δ k)²``, pose covariance; with ``drift_consider`` /
``residual_scaling`` the reported covariance also carries the drift as a consider
parameter and the residual variance factor, as the filters'). The landmarks still
tracked are solved whenever their state is asked for (:meth:`table`), so the final map
after the last image holds the optimum of every track over all its sightings.

What the output shows for ``batch`` (same records as the filters):

- a new landmark: its undelayed initial state (the same ray point and flat ellipsoid as
  the filters'), ``updates = 0``;
- a solved landmark: the optimum, ``updates`` = the sightings used, ``nis`` = the fit's
  ``χ²`` scaled to 2 degrees of freedom (``2 cost / (2 n − 3)``, about 2 when the noise
  model is right), ``last_r = 1``;
- a landmark whose solve did not converge keeps its initial state with ``updates = 0``,
  and its diagnostics row has :data:`~ratkf_cli.estimation.records.FLAG_NOT_CONVERGED`;
- one ``UpdateDiagnostics`` per landmark solved at the image of its track's end (the
  residual of its last sighting, its depth and σ in the last camera that saw it); a
  sighting by itself is no update.

Memory: the sightings of the live tracks and the poses they refer to (ended tracks are
dropped once solved).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.bank import LandmarkFilterBank
from ratkf_cli.estimation.bank_inputs import as_ids, as_px, empty_batch, first_occurrences
from ratkf_cli.estimation.noise import (
    drift_sensitivity_batch,
    pixel_variance,
    variance_factor,
    white_residual_sq,
)
from ratkf_cli.estimation.observation import (
    check_intrinsics,
    check_pose,
    jacobian_from_projection,
    pose_jacobian,
)
from ratkf_cli.estimation.offline import (
    REASON_BEHIND_CAMERA,
    Cameras,
    Sightings,
    Solution,
    solve_landmarks,
)
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.records import (
    FLAG_NEGATIVE_DEPTH,
    FLAG_NOT_CONVERGED,
    STATUS_DIVERGED,
    STATUS_LOST,
    STATUS_TRACKED,
    LandmarkTable,
    UpdateBatch,
)
from ratkf_cli.estimation.tails import misfit_factor, tails_on
from ratkf_cli.geometry.pose import CameraPose

__all__ = ["OfflineBank"]

_MIN_COMPACT = 4096


def _grown(old: NDArray[Any], capacity: int, n: int) -> NDArray[Any]:
    new: NDArray[Any] = np.zeros((capacity, *old.shape[1:]), dtype=old.dtype)
    new[:n] = old[:n]
    return new


class OfflineBank(LandmarkFilterBank):
    """Multi-view least-squares landmarks, solved when their track ends (see module)."""

    METHODS = ("batch",)
    #: λ against the noise the solve assumed (with the consider drift on; noise.py)
    DRIFT_AWARE_LAMBDA = True

    def __init__(self, method: str, params: FilterParams) -> None:
        """Empty bank; prefer :func:`~ratkf_cli.estimation.make_filter`."""
        super().__init__(method, params)
        # sightings of live tracks (rows < _n_obs; _obs_live false once solved at the end)
        self._n_obs = 0
        self._obs_row = np.zeros(1024, dtype=np.intp)
        self._obs_cam = np.zeros(1024, dtype=np.intp)
        self._obs_z = np.zeros((1024, 2))
        self._obs_age = np.zeros(1024)
        self._obs_w = np.ones(1024)  # pixel-variance weight of each sighting (misfit)
        self._obs_live = np.zeros(1024, dtype=bool)
        # the camera of every image a live sighting refers to
        self._n_cam = 0
        self._cam_KR = np.zeros((64, 3, 3))
        self._cam_t = np.zeros((64, 3))
        self._cam_cov = np.zeros((64, 6, 6))
        self._cam_pivot = np.zeros((64, 3))
        self._any_cov = False
        self._last_cam: tuple[CameraPose, bytes] | None = None
        self._pending: list[UpdateBatch] = []

    def _allocate(self, capacity: int) -> None:
        n = self._n
        old = getattr(self, "_x0", None)
        super()._allocate(capacity)
        if old is None:
            self._misfit_w = np.ones(capacity)  # the current sighting's weight max(1, m²)
            self._x0 = np.zeros((capacity, 3))
            self._P0 = np.zeros((capacity, 3, 3))
            self._dirty = np.zeros(capacity, dtype=bool)
        else:
            self._misfit_w = _grown(self._misfit_w, capacity, n)
            self._x0 = _grown(self._x0, capacity, n)
            self._P0 = _grown(self._P0, capacity, n)
            self._dirty = _grown(self._dirty, capacity, n)

    # -- storage of sightings ---------------------------------------------------------

    def _camera(self, K: NDArray[np.float64], pose: CameraPose) -> int:
        """Index of the camera (``K``, ``pose``) in the camera table (appended once)."""
        key = K.tobytes()
        last = self._last_cam
        if last is not None and last[0] is pose and last[1] == key:
            return self._n_cam - 1
        R, t, cov, pivot = check_pose(pose)
        if self._n_cam == self._cam_t.shape[0]:
            cap = 2 * self._n_cam
            self._cam_KR = _grown(self._cam_KR, cap, self._n_cam)
            self._cam_t = _grown(self._cam_t, cap, self._n_cam)
            self._cam_cov = _grown(self._cam_cov, cap, self._n_cam)
            self._cam_pivot = _grown(self._cam_pivot, cap, self._n_cam)
        c = self._n_cam
        self._cam_KR[c] = K @ R.T
        self._cam_t[c] = t
        self._cam_pivot[c] = pivot
        self._cam_cov[c] = 0.0 if cov is None else cov
        self._any_cov |= cov is not None
        self._n_cam += 1
        self._last_cam = (pose, key)
        return c

    def _add_sightings(
        self,
        rows: NDArray[np.intp],
        z: NDArray[np.float64],
        age: NDArray[Any],
        cam: int,
        weight: NDArray[np.float64] | None = None,
    ) -> None:
        """Append the sightings ``z`` ``(k, 2)`` of ``rows`` (age: images since the first;
        ``weight``: their pixel-variance factors, 1 when ``None``)."""
        k = rows.shape[0]
        need = self._n_obs + k
        if need > self._obs_row.shape[0]:
            cap = max(2 * self._obs_row.shape[0], need)
            n = self._n_obs
            self._obs_row = _grown(self._obs_row, cap, n)
            self._obs_cam = _grown(self._obs_cam, cap, n)
            self._obs_z = _grown(self._obs_z, cap, n)
            self._obs_age = _grown(self._obs_age, cap, n)
            self._obs_w = _grown(self._obs_w, cap, n)
            self._obs_live = _grown(self._obs_live, cap, n)
        new = slice(self._n_obs, need)
        self._obs_row[new] = rows
        self._obs_cam[new] = cam
        self._obs_z[new] = z
        self._obs_age[new] = age
        self._obs_w[new] = 1.0 if weight is None else weight
        self._obs_live[new] = True
        self._n_obs = need
        self._dirty[rows] = True

    def _compact_sightings(self) -> None:
        """Drop the sightings of solved tracks and the cameras nothing refers to any more."""
        n = self._n_obs
        live = np.flatnonzero(self._obs_live[:n])
        if n - live.shape[0] < max(_MIN_COMPACT, live.shape[0]):
            return
        used, cam = np.unique(self._obs_cam[live], return_inverse=True)
        keep_last = self._last_cam is not None and (
            used.shape[0] == 0 or used[-1] != self._n_cam - 1
        )
        if keep_last:  # the current image's camera stays the last one
            used = np.append(used, self._n_cam - 1)
        k = live.shape[0]
        self._obs_row[:k] = self._obs_row[live]
        self._obs_z[:k] = self._obs_z[live]
        self._obs_age[:k] = self._obs_age[live]
        self._obs_w[:k] = self._obs_w[live]
        self._obs_cam[:k] = cam
        self._obs_live[:k] = True
        self._obs_live[k:n] = False
        self._n_obs = k
        c = used.shape[0]
        self._cam_KR[:c] = self._cam_KR[used]
        self._cam_t[:c] = self._cam_t[used]
        self._cam_cov[:c] = self._cam_cov[used]
        self._cam_pivot[:c] = self._cam_pivot[used]
        self._n_cam = c

    # -- solving ----------------------------------------------------------------------

    @staticmethod
    def _solver(
        n: int,
        sightings: Sightings,
        cameras: Cameras,
        fallback_xyz: NDArray[np.float64],
        fallback_cov: NDArray[np.float64],
        min_depth_m: float,
    ) -> Solution:
        """The solve of :meth:`_solve` (a subclass may add to it: ``refined``)."""
        return solve_landmarks(
            n, sightings, cameras, fallback_xyz, fallback_cov, min_depth_m=min_depth_m
        )

    def _pixel_var(self, age: NDArray[np.float64]) -> NDArray[np.float64]:
        """The filters' pixel variance ``σpx² + (δ k)²`` of sightings of age ``k``."""
        var = pixel_variance(self.params, age)
        return np.full(age.shape[0], float(self.params.pixel_sigma_px) ** 2) if var is None else var

    def _solve(self, rows: NDArray[np.intp]) -> tuple[NDArray[np.intp], Solution]:
        """Solve the landmarks ``rows`` from their live sightings and store the result.

        Returns the rows (sorted) and the :class:`Solution` in that order.
        """
        rows = np.unique(rows)
        n = self._n_obs
        sel = np.flatnonzero(self._obs_live[:n] & np.isin(self._obs_row[:n], rows))
        c = self._n_cam
        sol = self._solver(
            rows.shape[0],
            Sightings(
                landmark=np.searchsorted(rows, self._obs_row[sel]),
                camera=self._obs_cam[sel],
                z_px=self._obs_z[sel],
                pixel_var=self._pixel_var(self._obs_age[sel]) * self._obs_w[sel],
            ),
            Cameras(
                KR=self._cam_KR[:c],
                center_w=self._cam_t[:c],
                pose_cov=self._cam_cov[:c] if self._any_cov else None,
                pivot_w=self._cam_pivot[:c],
            ),
            self._x0[rows],
            self._P0[rows],
            float(self.params.min_depth_m),
        )
        if tails_on(self.params):
            sol = self._tail_covariances(sol, sel, rows)
        conv = sol.converged
        self._x[rows] = sol.positions_xyz
        self._set_P(rows, sol.covariances)
        self._updates[rows] = np.where(conv, sol.sightings, 0).astype(np.uint32)
        dof = np.maximum(2 * sol.sightings - 3, 1)
        self._nis[rows] = np.where(conv, 2.0 * sol.cost / dof, 0.0)
        self._last_r[rows] = 1.0
        self._dirty[rows] = False
        return rows, sol

    def _tail_covariances(
        self, sol: Solution, sel: NDArray[np.intp], rows: NDArray[np.intp]
    ) -> Solution:
        """``sol`` with each converged landmark's covariance ``λ (C + δ² B Bᵀ)`` (its depth σ
        also with the misfit factor ``μ``, which the bank's tables apply): the drift
        as a consider parameter (:func:`~ratkf_cli.estimation.noise.drift_sensitivity_batch`)
        and the residual variance factor (:func:`~ratkf_cli.estimation.noise.variance_factor`)
        over the sightings ``sel`` it was solved from (``rows``: the landmarks, sorted)."""
        lm = np.searchsorted(rows, self._obs_row[sel])
        cam = self._obs_cam[sel]
        cov = self._cam_cov[cam] if self._any_cov else None
        # each sighting's camera and point, gathered once for the three uses below
        KR, center, pivot = self._cam_KR[cam], self._cam_t[cam], self._cam_pivot[cam]
        X, sigma, age = sol.positions_xyz[lm], float(self.params.pixel_sigma_px), self._obs_age[sel]
        var = self._pixel_var(age) * self._obs_w[sel]  # the solve's noise by sighting
        drift = var - sigma**2 if self.DRIFT_AWARE_LAMBDA and self.params.drift_consider else None
        q = white_residual_sq(self._obs_z[sel], X, KR, center, cov, pivot, sigma, drift)
        conv = sol.converged
        C = sol.covariances
        if self.params.drift_consider and float(self.params.tracker_drift_px) > 0.0:
            W = self._obs_noise(KR, center, pivot, var, X, cov)
            B = drift_sensitivity_batch(sol.positions_xyz, C, lm, KR, center, W, age)
            consider = float(self.params.tracker_drift_px) ** 2 * (B @ B.transpose(0, 2, 1))
            C = np.where(conv[:, None, None], C + consider, C)
        if self.params.residual_scaling:
            total = np.bincount(lm, weights=q, minlength=rows.shape[0]).astype(np.float64)
            lam = np.where(conv, variance_factor(total, sol.sightings), 1.0)
            C = C * lam[:, None, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.trace(C, axis1=1, axis2=2) / np.trace(sol.covariances, axis1=1, axis2=2)
        ratio = np.where(np.isfinite(ratio) & (ratio > 0), ratio, 1.0)
        if self.params.misfit_scaling:  # the table's covariance gets μ (tails.reported_covariances)
            ratio = ratio * misfit_factor(self._misfit_sq.take(rows), self._misfit_n.take(rows))
        return replace(sol, covariances=C, sigma_depth_last=sol.sigma_depth_last * np.sqrt(ratio))

    def _obs_noise(
        self,
        KR: NDArray[np.float64],
        center: NDArray[np.float64],
        pivot: NDArray[np.float64],
        var: NDArray[np.float64],
        X: NDArray[np.float64],
        cov: NDArray[np.float64] | None,
    ) -> NDArray[np.float64]:
        """``(S, 2, 2)`` inverse observation noise of ``S`` sightings at the points ``X``
        ``(S, 3)``, seen by cameras ``K Rᵀ`` ``(S, 3, 3)`` at ``center`` / ``pivot`` ``(S, 3)``
        with pose covariances ``cov`` ``(S, 6, 6)`` or ``None``: pixel variance by age
        ``var`` ``(S,)`` and the pose covariance (the solver's)."""
        Wm = np.zeros((X.shape[0], 2, 2))
        Wm[:, 0, 0] = var
        Wm[:, 1, 1] = var
        if cov is not None:
            ND = np.einsum("sij,sj->si", KR, X - center)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv_d = 1.0 / ND[:, 2]
                h = ND[:, :2] * inv_d[:, None]
                H = jacobian_from_projection(h, inv_d, KR)
                J = pose_jacobian(H, X, pivot)
                Wm = Wm + J @ cov @ J.transpose(0, 2, 1)
        det = Wm[:, 0, 0] * Wm[:, 1, 1] - Wm[:, 0, 1] ** 2
        inv = np.empty_like(Wm)
        inv[:, 0, 0] = Wm[:, 1, 1] / det
        inv[:, 1, 1] = Wm[:, 0, 0] / det
        inv[:, 0, 1] = inv[:, 1, 0] = -Wm[:, 0, 1] / det
        return np.where(np.isfinite(inv), inv, 0.0)

    def _solve_dirty(self, rows: NDArray[np.intp]) -> None:
        """Solve the tracked ``rows`` that have new sightings (and at least two)."""
        need = rows[
            self._dirty.take(rows)
            & (self._status.take(rows) == STATUS_TRACKED)
            & (self._sightings.take(rows) >= 2)
        ]
        if need.shape[0]:
            self._solve(need)

    # -- the bank interface -----------------------------------------------------------

    def _on_created(
        self,
        rows: NDArray[np.intp],
        z: NDArray[np.float64],
        K: NDArray[np.float64],
        pose: CameraPose,
    ) -> None:
        """Keep the undelayed initial state (the fallback) and the first sighting."""
        self._misfit_w[rows] = 1.0
        self._x0[rows] = self._x[rows]
        self._P0[rows] = self._get_P(rows)
        self._add_sightings(rows, z, np.zeros(rows.shape[0]), self._camera(K, pose))

    def update(
        self,
        ids: NDArray[np.uint64],
        z_px: NDArray[np.float64],
        K: NDArray[np.float64],
        pose: CameraPose,
    ) -> UpdateBatch:
        """Record the sightings of the tracked landmarks; no estimate changes here.

        Args and validation as :meth:`LandmarkFilterBank.update`; ``sightings`` grows as
        for the filters.

        Returns:
            The diagnostics of the landmarks solved since the last call (the tracks that
            ended at this image, :meth:`mark_lost`), one row each.
        """
        ids_a = as_ids(ids)
        z = as_px("z_px", z_px, ids_a.shape[0])
        Kc = check_intrinsics(K)
        check_pose(pose)
        keep, _ = first_occurrences(ids_a)
        known, rows = self._lookup(ids_a[keep])
        keep, rows = keep[known], rows[known]
        status = self._status.take(rows)
        seen = status != STATUS_DIVERGED  # (never set by this bank)
        self._sightings[rows[seen]] += 1
        tracked = status == STATUS_TRACKED
        keep, rows = keep[tracked], rows[tracked]
        if rows.shape[0]:
            age = self._sightings.take(rows).astype(np.int64) - 1
            weight = None
            if self.params.misfit_weighting:  # add_misfits' weight, for this sighting only
                weight = self._misfit_w.take(rows)
                self._misfit_w[rows] = 1.0
            self._add_sightings(rows, z[keep], age, self._camera(Kc, pose), weight)
        pending, self._pending = self._pending, []
        if not pending:
            return empty_batch()
        if len(pending) == 1:
            return pending[0]
        return UpdateBatch(
            *(
                np.concatenate([getattr(b, f) for b in pending])
                for f in UpdateBatch.__dataclass_fields__
            )
        )

    def add_misfits(self, ids: NDArray[np.uint64], misfit: NDArray[np.floating]) -> None:
        """As :meth:`LandmarkFilterBank.add_misfits`; with ``params.misfit_weighting`` also
        the pixel-variance weight ``max(1, m²)`` of the next sighting (1 without a misfit)."""
        super().add_misfits(ids, misfit)
        if not (self.params.misfit_weighting and self.USES_MISFIT):
            return
        ids_a = as_ids(ids)
        m = np.asarray(misfit, dtype=np.float64).reshape(-1)
        known, rows = self._lookup(ids_a)
        w = np.where(np.isfinite(m), np.maximum(m * m, 1.0), 1.0)
        self._misfit_w[rows[known]] = w[known]

    def mark_lost(self, ids: NDArray[np.uint64]) -> None:
        """The tracks ended: ``TRACKED`` → ``LOST``, and each is solved from all its
        sightings (the diagnostics come with the next :meth:`update`)."""
        ids_a = as_ids(ids)
        if ids_a.shape[0] == 0:
            return
        known, rows = self._lookup(ids_a)
        rows = rows[known]
        rows = np.unique(rows[self._status.take(rows) == STATUS_TRACKED])
        if rows.shape[0] == 0:
            return
        solved, sol = self._solve(rows)
        self._status[solved] = STATUS_LOST
        self._pending.append(_solved_batch(self._ids.take(solved), sol))
        n = self._n_obs
        self._obs_live[:n] &= ~np.isin(self._obs_row[:n], solved)
        self._compact_sightings()

    def retire(self, ids: NDArray[np.uint64]) -> LandmarkTable:
        """As :meth:`LandmarkFilterBank.retire`, each track solved from all its sightings
        first (:meth:`mark_lost`; its diagnostics come with the next :meth:`update`)."""
        self.mark_lost(ids)
        return super().retire(ids)

    def _compact_rows(self, kept: NDArray[np.intp]) -> None:
        """Move this bank's rows like the base storage; sightings follow their landmark
        (a retired landmark has none left: :meth:`retire` solved it first)."""
        k = kept.shape[0]
        self._misfit_w[:k] = self._misfit_w.take(kept, axis=0)
        self._x0[:k] = self._x0.take(kept, axis=0)
        self._P0[:k] = self._P0.take(kept, axis=0)
        self._dirty[:k] = self._dirty.take(kept, axis=0)
        new_row = np.full(self._n, -1, dtype=np.intp)
        new_row[kept] = np.arange(k)
        n = self._n_obs
        self._obs_live[:n] &= new_row[self._obs_row[:n]] >= 0
        self._obs_row[:n] = np.where(self._obs_live[:n], new_row[self._obs_row[:n]], 0)
        self._compact_sightings()

    def frame_tables(
        self, changed: NDArray[np.uint64], every: bool
    ) -> tuple[LandmarkTable, LandmarkTable | None]:
        """As :meth:`LandmarkFilterBank.frame_tables`, each table made on its own (what
        :meth:`table` solves depends on the ids asked for)."""
        active = self.table() if every else None
        return self.table(changed), active

    def table(self, ids: NDArray[np.uint64] | None = None) -> LandmarkTable:
        """As :meth:`LandmarkFilterBank.table`; the tracked landmarks asked for are solved
        first from their sightings so far (so the final map is the optimum of every track)."""
        if ids is None:
            rows = self._sorted_rows
        else:
            known, rows = self._lookup(as_ids(ids))
            rows = rows[known]
        self._solve_dirty(rows)
        return super().table(ids)


def _solved_batch(ids: NDArray[np.uint64], sol: Solution) -> UpdateBatch:
    """One diagnostics row per solved landmark (see the module)."""
    m = ids.shape[0]
    conv = sol.converged
    flags = np.where(conv, 0, FLAG_NOT_CONVERGED) | np.where(
        sol.reason == REASON_BEHIND_CAMERA, FLAG_NEGATIVE_DEPTH, 0
    )
    dof = np.maximum(2 * sol.sightings - 3, 1)
    return UpdateBatch(
        landmark_ids=ids,
        innovation=sol.last_residual_px,
        nis=np.where(conv, 2.0 * sol.cost / dof, 0.0),
        r_dims=np.ones((m, 2)),
        r=np.ones(m),
        depth_before=sol.depth_last,
        depth_after=sol.depth_last,
        sigma_depth=sol.sigma_depth_last,
        flags=flags.astype(np.uint8),
    )
