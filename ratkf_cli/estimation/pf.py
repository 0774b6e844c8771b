"""A regularised particle filter per landmark (``pf``), for comparison only: it is slow.

Each landmark carries ``pf_particles`` Cartesian particles drawn at its first sighting from
the same initial Gaussian as the Kalman methods. An image multiplies the weights by the
Gaussian pixel likelihood ``N(z; h(X_i), Rz)`` (``Rz``: pixel noise plus the pose
covariance through the projection Jacobian at the mean, as for the other methods); a
particle at or behind the current camera gets weight 0 (so no NaN can appear). When the
effective sample size falls under half the particles, they are resampled (systematic
resampling) and jittered with a Gaussian kernel of the optimal bandwidth
``h = (4 / ((n + 2) N))^(1/(n + 4))`` times the weighted covariance (the regularised
particle filter: a static state would otherwise collapse onto a few particles). The
landmark's position and covariance are the weighted mean and covariance of its particles.
A landmark whose particles all get weight 0 is diverged.

Cost: ``pf_particles`` projections per landmark and image, ~10³ times an EKF update; memory
``24 · pf_particles`` bytes per landmark.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.bank import LandmarkFilterBank
from ratkf_cli.estimation.kernel import StepResult
from ratkf_cli.estimation.noise import pixel_variance
from ratkf_cli.estimation.observation import (
    check_intrinsics,
    check_pose,
    jacobian_from_projection,
    pose_jacobian,
)
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.records import FLAG_GATED, FLAG_NEGATIVE_DEPTH
from ratkf_cli.geometry.pose import CameraPose

__all__ = ["PfFilterBank"]


#: a particle cloud whose narrowest variance is below this fraction of the pixel noise's
#: lateral variance (a spread 30x narrower in std) has collapsed
_COLLAPSE_FRACTION = 1e-3


def _weighted_moments(
    X: NDArray[np.float64], w: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weighted mean ``(M, 3)`` and covariance ``(M, 3, 3)`` of particles ``(M, Np, 3)``."""
    mean = np.einsum("mp,mpk->mk", w, X)
    d = X - mean[:, None, :]
    C = np.einsum("mp,mpk,mpl->mkl", w, d, d)
    return mean, 0.5 * (C + C.transpose(0, 2, 1))


class PfFilterBank(LandmarkFilterBank):
    """Cartesian landmarks estimated by a regularised particle filter each (see module)."""

    METHODS = ("pf",)

    def __init__(self, method: str, params: FilterParams) -> None:
        self._np = int(params.pf_particles)
        self._rng = np.random.default_rng(int(params.seed))
        super().__init__(method, params)

    def _allocate(self, capacity: int) -> None:
        old_p = getattr(self, "_particles", None)
        old_w = getattr(self, "_logw", None)
        n = self._n
        super()._allocate(capacity)
        self._particles: NDArray[np.float64] = np.zeros((capacity, self._np, 3))
        self._logw: NDArray[np.float64] = np.zeros((capacity, self._np))
        if old_p is not None and old_w is not None:
            self._particles[:n] = old_p[:n]
            self._logw[:n] = old_w[:n]

    def _compact_rows(self, kept: NDArray[np.intp]) -> None:
        k = kept.shape[0]
        self._particles[:k] = self._particles.take(kept, axis=0)
        self._logw[:k] = self._logw.take(kept, axis=0)

    def _on_created(
        self,
        rows: NDArray[np.intp],
        z: NDArray[np.float64],
        K: NDArray[np.float64],
        pose: CameraPose,
    ) -> None:
        P0 = self._get_P(rows)
        jitter = 1e-12 * np.trace(P0, axis1=1, axis2=2)[:, None, None] * np.eye(3)
        L = np.linalg.cholesky(P0 + jitter)
        e = self._rng.standard_normal((rows.shape[0], self._np, 3))
        self._particles[rows] = self._x[rows][:, None, :] + np.einsum("mkl,mpl->mpk", L, e)
        self._logw[rows] = 0.0

    def _step_store(
        self,
        rows: NDArray[np.intp],
        z: NDArray[np.float64],
        K: NDArray[np.float64],
        pose: CameraPose,
        sightings: NDArray[np.uint32] | None = None,
        n_updates: NDArray[np.uint32] | None = None,
    ) -> StepResult:
        """Weight, resample and store the particles of ``rows`` (they are this bank's own
        rows, so it gathers them itself rather than through a kernel block)."""
        Kc = check_intrinsics(K)
        R, t, cov, pivot = check_pose(pose)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
            res = self._pf_update(rows, np.asarray(z, dtype=np.float64), Kc, R, t, cov, pivot)
        self._x[rows] = res.positions_xyz
        self._set_P(rows, res.covariances)
        return res

    def _pf_update(
        self,
        rows: NDArray[np.intp],
        z: NDArray[np.float64],
        Kc: NDArray[np.float64],
        R: NDArray[np.float64],
        t: NDArray[np.float64],
        cov: NDArray[np.float64] | None,
        pivot: NDArray[np.float64],
    ) -> StepResult:
        # Long: one particle-filter step, kept whole so the seeded draws stay in one visible order
        p = self.params
        M = rows.shape[0]
        x = self._x[rows]
        P = self._get_P(rows)
        Xp = self._particles[rows]  # (M, Np, 3)
        logw = self._logw[rows]
        KR = Kc @ R.T
        a = R[:, 2]
        depth = (x - t) @ a
        ND = (Xp - t) @ KR.T  # (M, Np, 3)
        front = (ND[:, :, 2] > 0.0) & (((Xp - t) @ a) > p.min_depth_m)
        Dsafe = np.where(front, ND[:, :, 2], 1.0)
        Y = ND[:, :, :2] / Dsafe[:, :, None]
        ok = np.isfinite(depth) & (depth > p.min_depth_m)
        Rz, Ri = self._pixel_noise(rows, x, ok, KR, t, cov, pivot)
        # prior weights, predicted pixel and its spread (for NIS and the gate)
        w_prior = np.exp(logw - logw.max(axis=1, keepdims=True)) * front
        wsum = w_prior.sum(axis=1)
        ok &= wsum > 0.0
        w_prior = w_prior / np.where(ok, wsum, 1.0)[:, None]
        ybar = np.einsum("mp,mpk->mk", w_prior, Y)
        dY = Y - ybar[:, None, :]
        S = np.einsum("mp,mpk,mpl->mkl", w_prior, dY, dY) + Rz
        Sdet = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] ** 2
        delta = np.where(ok[:, None], z - ybar, 0.0)
        nis = np.where(
            ok,
            (
                S[:, 1, 1] * delta[:, 0] ** 2
                - 2 * S[:, 0, 1] * delta[:, 0] * delta[:, 1]
                + S[:, 0, 0] * delta[:, 1] ** 2
            )
            / np.where(Sdet > 0, Sdet, 1.0),
            0.0,
        )
        gated = np.zeros(M, dtype=bool)
        if p.gate_nis is not None:
            gated = ok & (self._updates[rows] >= p.gate_min_updates) & ~(nis <= p.gate_nis)
        # weights × likelihood
        e = z[:, None, :] - Y
        ll = -0.5 * np.einsum("mpk,mkl,mpl->mp", e, Ri, e)
        new_logw = np.where(front, logw + ll, -np.inf)
        top = new_logw.max(axis=1)
        alive = np.isfinite(top)
        applied = ok & ~gated & alive
        w = np.exp(new_logw - np.where(alive, top, 0.0)[:, None])
        w = w / np.where(applied, w.sum(axis=1), 1.0)[:, None]
        mean, C = _weighted_moments(Xp, np.where(applied[:, None], w, 1.0 / self._np))
        # resample (systematic) + regularisation where the effective sample size is low
        ess = 1.0 / np.maximum((w * w).sum(axis=1), 1e-300)
        resample = applied & (ess < 0.5 * self._np)
        Xnew = Xp.copy()
        lw_new = np.where(applied[:, None], np.log(w), logw)  # log 0 = −inf: a dead particle
        self._resample(np.flatnonzero(resample), w, Xp, Xnew, lw_new, mean, C)
        finite = np.isfinite(mean).all(axis=1) & np.isfinite(C).all(axis=(1, 2))
        store = applied & finite
        self._particles[rows[store]] = Xnew[store]
        self._logw[rows[store]] = lw_new[store]
        x_out = np.where(store[:, None], mean, x)
        P_out = np.where(store[:, None, None], C, P)
        depth_after = (x_out - t) @ a
        behind = store & ~(depth_after > 0.0)
        # particle collapse (sample impoverishment): a prior that misses the landmark
        # leaves the weight on one particle, resampling copies it, and the cloud, its
        # covariance (eigenvalues of 1e-25 m^2 seen) and every later weight stay
        # degenerate: the pf has lost the landmark. Detected as a narrowest spread far
        # below what the pixel noise allows: (depth * sigma_px / f)^2 / sightings
        f = min(float(Kc[0, 0]), float(Kc[1, 1]))
        var = self._pixel_var(rows)
        floor = (depth_after / f) ** 2 * var / np.maximum(self._sightings[rows], 1)
        narrowest = np.linalg.eigvalsh(np.where(store[:, None, None], C, np.eye(3)))[:, 0]
        collapsed = store & (narrowest < _COLLAPSE_FRACTION * floor)
        diverged = ~ok | (ok & ~gated & ~alive) | (applied & ~finite) | behind | collapsed
        anchor_depth = ((x_out - self._anchor_center[rows]) * self._anchor_axis[rows]).sum(axis=1)
        diverged |= store & ~(anchor_depth > 0.0)
        flags = gated.view(np.uint8) * np.uint8(FLAG_GATED) | (
            behind | (~ok & ~(depth > 0.0))
        ).view(np.uint8) * np.uint8(FLAG_NEGATIVE_DEPTH)
        return StepResult(
            positions_xyz=x_out,
            covariances=P_out,
            applied=applied,
            diverged=diverged,
            innovation=delta,
            nis=nis,
            r_dims=np.ones((M, 2)),
            r=applied.astype(np.float64),
            depth_before=np.where(np.isfinite(depth), depth, 0.0),
            depth_after=depth_after,
            sigma_depth=np.sqrt(np.maximum(np.einsum("k,mkl,l->m", a, P_out, a), 0.0)),
            flags=flags,
        )

    def _resample(
        self,
        idx: NDArray[np.intp],
        w: NDArray[np.float64],
        Xp: NDArray[np.float64],
        Xnew: NDArray[np.float64],
        lw_new: NDArray[np.float64],
        mean: NDArray[np.float64],
        C: NDArray[np.float64],
    ) -> None:
        """Systematic resampling and regularisation of the landmarks ``idx`` (rows of the
        batch): new particles into ``Xnew``, zero log-weights into ``lw_new``, their
        moments into ``mean`` ``(M, 3)`` and ``C`` ``(M, 3, 3)``; ``w`` ``(M, Np)`` are the
        normalised weights and ``Xp`` ``(M, Np, 3)`` the particles."""
        if not idx.size:
            return
        cdf = np.cumsum(w[idx], axis=1)
        cdf[:, -1] = 1.0
        u = (self._rng.random((idx.size, 1)) + np.arange(self._np)[None, :]) / self._np
        # one searchsorted for every row: offset row k by k (cdf and u are in [0, 1])
        off = np.arange(idx.size, dtype=np.float64)[:, None]
        flat = np.searchsorted((cdf + off).ravel(), (u + off).ravel())
        pick = np.minimum(
            flat.reshape(idx.size, self._np) - off.astype(np.intp) * self._np, self._np - 1
        )
        Xr = np.take_along_axis(Xp[idx], pick[:, :, None], axis=1)
        hbw = (4.0 / (5.0 * self._np)) ** (1.0 / 7.0)  # n = 3
        Cj = C[idx] * hbw**2
        trace = np.trace(Cj, axis1=1, axis2=2)
        Lj = np.linalg.cholesky(Cj + (1e-12 * trace + 1e-300)[:, None, None] * np.eye(3))
        Xr = Xr + np.einsum("mkl,mpl->mpk", Lj, self._rng.standard_normal(Xr.shape))
        Xnew[idx] = Xr
        lw_new[idx] = 0.0
        mean_r, C_r = _weighted_moments(Xr, np.full((idx.size, self._np), 1.0 / self._np))
        mean[idx], C[idx] = mean_r, C_r

    def _pixel_var(self, rows: NDArray[np.intp]) -> Any:
        """Pixel variance, px²: a float, or ``(M,)`` with a tracker drift."""
        pv = pixel_variance(self.params, self._sightings[rows] - 1)
        return float(self.params.pixel_sigma_px) ** 2 if pv is None else pv

    def _pixel_noise(
        self,
        rows: NDArray[np.intp],
        x: NDArray[np.float64],
        ok: NDArray[np.bool_],
        KR: NDArray[np.float64],
        t: NDArray[np.float64],
        cov: NDArray[np.float64] | None,
        pivot: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``Rz`` ``(M, 2, 2)`` px² (pixel noise and the pose covariance through ``H`` at the
        means ``x`` ``(M, 3)``, where ``ok``) and its inverse."""
        M = rows.shape[0]
        var = self._pixel_var(rows)
        Rz = np.zeros((M, 2, 2))
        Rz[:, 0, 0] = var
        Rz[:, 1, 1] = var
        if cov is not None:
            NDm = (x - t) @ KR.T
            Dm = np.where(ok, NDm[:, 2], 1.0)
            H = jacobian_from_projection(NDm[:, :2] / Dm[:, None], 1.0 / Dm, KR)
            J = pose_jacobian(H, x, pivot)
            Rz = Rz + J @ cov @ J.transpose(0, 2, 1)
        det = Rz[:, 0, 0] * Rz[:, 1, 1] - Rz[:, 0, 1] ** 2
        Ri = (
            np.stack(
                (
                    np.stack((Rz[:, 1, 1], -Rz[:, 0, 1]), -1),
                    np.stack((-Rz[:, 0, 1], Rz[:, 0, 0]), -1),
                ),
                axis=1,
            )
            / det[:, None, None]
        )
        return Rz, Ri
