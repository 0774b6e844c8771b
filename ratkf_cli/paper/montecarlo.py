"""Monte-Carlo study on simulated projections: every method, side by side.

No tracker and no image: each landmark is a true point at a known depth, seen by a short
sequence of cameras whose projections get Gaussian pixel noise. Landmarks come in groups
that share a camera trajectory (random baseline length, direction and small rotations) and
a true depth (random, 2 to 20 m); every landmark is initialised undelayed at its first
(noisy) pixel with a wrong depth: ``far`` puts it 3 times too far, ``near`` 3 times too
near, with the default ``σ = d₀ / 2`` along the ray. Scores, per method and setting:

- divergence rate: the landmark ended ``STATUS_DIVERGED`` or behind its first camera;
- median relative error ``‖X − X*‖ / d*``;
- integrity: the true point inside the 99.7 % ellipsoid (``NEES ≤ χ²₃(0.997)``), over
  every landmark (a diverged landmark fails);
- ANEES: the mean NEES over the landmarks that did not diverge, 3 for a consistent 3-D
  estimate (the one definition of ``ratkf eval``, :mod:`ratkf_cli.evaluation.metrics`);
- time per update, measured separately on one large batch (10,000 landmarks; 1,000
  for ``pf``; for ``batch``, the offline reference, the sighting plus its share of the
  multi-view solve of the track's end, per landmark).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from ratkf_cli.estimation import METHODS, STATUS_DIVERGED, FilterParams, make_filter
from ratkf_cli.geometry.pose import CameraPose

__all__ = [
    "MethodScore",
    "MonteCarloConfig",
    "MonteCarloResult",
    "run_monte_carlo",
    "time_all",
    "time_updates",
]

#: Intrinsics of the simulated camera (640 × 480, f = 500 px).
K_SIM = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
#: NEES bound of the 99.7 % ellipsoid, 3 degrees of freedom.
NEES_997 = float(chi2.ppf(0.997, 3))
#: Initial depth over true depth per setting.
SETTINGS: dict[str, float] = {"far": 3.0, "near": 1.0 / 3.0}


@dataclass(frozen=True, slots=True)
class MonteCarloConfig:
    """Size and randomness of the study.

    Attributes:
        landmarks: landmarks per setting.
        group_size: landmarks sharing one trajectory and true depth.
        images: images after the first sighting.
        pixel_sigma_px: pixel noise, px (also the filters' ``pixel_sigma_px``).
        seed: seed of everything random.
        methods: methods compared.
        settings: setting names (keys of :data:`SETTINGS`).
        timing_landmarks: batch size of the time-per-update measurement.
        pf_particles: particles per landmark of ``pf``.
    """

    landmarks: int = 2000
    group_size: int = 50
    images: int = 10
    pixel_sigma_px: float = 1.0
    seed: int = 0
    methods: tuple[str, ...] = tuple(m for m in METHODS if m != "refined")  # batch's variant
    settings: tuple[str, ...] = ("far", "near")
    timing_landmarks: int = 10_000
    pf_particles: int = 500


@dataclass(slots=True)
class MethodScore:
    """Scores of one method in one setting."""

    method: str
    setting: str
    landmarks: int
    diverged: int
    median_rel_error: float
    integrity: float
    anees: float
    us_per_update: float = math.nan

    @property
    def divergence_rate(self) -> float:
        """Fraction of landmarks that diverged."""
        return self.diverged / self.landmarks if self.landmarks else 0.0


@dataclass(slots=True)
class MonteCarloResult:
    """Scores of every method in every setting, and the configuration."""

    config: MonteCarloConfig
    scores: list[MethodScore] = field(default_factory=list)

    def score(self, method: str, setting: str) -> MethodScore:
        """The score of ``method`` in ``setting`` (KeyError when absent)."""
        for s in self.scores:
            if s.method == method and s.setting == setting:
                return s
        raise KeyError((method, setting))


def _pose(R: NDArray[np.float64], t: NDArray[np.float64], stamp: int) -> CameraPose:
    return CameraPose(stamp_ns=stamp, rotation_wc=R, center_w=t, covariance=None, pivot_w=t)


@dataclass(frozen=True, slots=True)
class _Group:
    depth: float
    points: NDArray[np.float64]  # (G, 3)
    poses: list[CameraPose]  # first camera then `images` more
    z: NDArray[np.float64]  # (images + 1, G, 2) noisy undistorted pixels


def _project(
    K: NDArray[np.float64], pose: CameraPose, X: NDArray[np.float64]
) -> NDArray[np.float64]:
    q = (X - pose.center_w) @ pose.rotation_wc
    uvw = q @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


def make_groups(cfg: MonteCarloConfig, rng: np.random.Generator) -> list[_Group]:
    """The random scenes (shared by every method and setting, so they are comparable)."""
    groups = []
    n_groups = max(1, math.ceil(cfg.landmarks / cfg.group_size))
    left = cfg.landmarks
    for _ in range(n_groups):
        g = min(cfg.group_size, left)
        left -= g
        depth = float(np.exp(rng.uniform(np.log(2.0), np.log(20.0))))
        # true points: random pixels of the first camera (identity pose) at that depth
        uv = rng.uniform([40.0, 40.0], [600.0, 440.0], size=(g, 2))
        rays = np.column_stack([uv, np.ones(g)]) @ np.linalg.inv(K_SIM).T
        points = rays * depth  # optical z = depth
        # trajectory: baseline 5 % to 50 % of the depth, random direction (mostly lateral)
        baseline = depth * rng.uniform(0.05, 0.5)
        d = np.array([rng.normal(), rng.normal(), 0.3 * rng.normal()])
        d /= np.linalg.norm(d)
        axis_rate = rng.normal(size=3) * math.radians(0.3)
        poses = [_pose(np.eye(3), np.zeros(3), 0)]
        for k in range(1, cfg.images + 1):
            frac = k / cfg.images
            R = Rotation.from_rotvec(axis_rate * k).as_matrix()
            poses.append(_pose(R, baseline * frac * d, k * 100_000_000))
        z = np.stack([_project(K_SIM, p, points) for p in poses])
        z = z + rng.normal(scale=cfg.pixel_sigma_px, size=z.shape)
        groups.append(_Group(depth, points, poses, z))
    return groups


def _score(
    method: str,
    setting: str,
    X: NDArray[np.float64],
    P: NDArray[np.float64],
    status: NDArray[np.uint8],
    truth: NDArray[np.float64],
    depths: NDArray[np.float64],
) -> MethodScore:
    err = X - truth
    # NEES = eᵀ P⁻¹ e (P symmetric PSD; a singular P gives inf)
    with np.errstate(all="ignore"):
        sol = np.linalg.solve(P + 1e-300 * np.eye(3), err[:, :, None])[:, :, 0]
        nees = np.einsum("mi,mi->m", err, sol)
    nees = np.where(np.isfinite(nees) & (nees >= 0.0), nees, np.inf)
    behind_first = ~(X[:, 2] > 0.0)  # the first camera is the world frame
    diverged = (status == STATUS_DIVERGED) | behind_first | ~np.isfinite(X).all(axis=1)
    rel = np.linalg.norm(err, axis=1) / depths
    good = ~diverged
    return MethodScore(
        method=method,
        setting=setting,
        landmarks=int(X.shape[0]),
        diverged=int(diverged.sum()),
        median_rel_error=float(np.median(np.where(np.isfinite(rel), rel, np.inf))),
        integrity=float(np.mean(good & (nees <= NEES_997))),
        anees=float(np.mean(nees[good])) if good.any() else math.inf,
    )


def run_setting(
    method: str, setting: str, groups: list[_Group], cfg: MonteCarloConfig
) -> MethodScore:
    """Run one method on every group of one setting and score the final estimates."""
    ratio = SETTINGS[setting]
    Xs, Ps, sts, truths, depths = [], [], [], [], []
    next_id = 0
    for g in groups:
        d0 = ratio * g.depth
        params = FilterParams(
            init_depth_m=d0,
            init_depth_sigma_m=d0 / 2.0,
            pixel_sigma_px=cfg.pixel_sigma_px,
            pf_particles=cfg.pf_particles,
            seed=cfg.seed + next_id,
        )
        bank = make_filter(method, params)
        n = g.points.shape[0]
        ids = np.arange(next_id, next_id + n, dtype=np.uint64)
        next_id += n
        bank.initialize(ids, g.z[0], g.z[0], K_SIM, g.poses[0])
        for k in range(1, len(g.poses)):
            bank.update(ids, g.z[k], K_SIM, g.poses[k])
        tab = bank.table(ids)
        Xs.append(tab.positions_xyz)
        Ps.append(tab.covariances)
        sts.append(tab.status)
        truths.append(g.points)
        depths.append(np.full(n, g.depth))
    return _score(
        method,
        setting,
        np.concatenate(Xs),
        np.concatenate(Ps),
        np.concatenate(sts),
        np.concatenate(truths),
        np.concatenate(depths),
    )


def _timing_setup(
    method: str, landmarks: int, cfg: MonteCarloConfig
) -> tuple[FilterParams, _Group]:
    g = make_groups(replace_landmarks(cfg, landmarks), np.random.default_rng(cfg.seed + 1))[0]
    params = FilterParams(
        init_depth_m=3.0 * g.depth,
        init_depth_sigma_m=1.5 * g.depth,
        pixel_sigma_px=cfg.pixel_sigma_px,
        pf_particles=cfg.pf_particles,
        gate_nis=None,
    )
    return params, g


def _time_once(method: str, params: FilterParams, g: _Group) -> float:
    """Seconds of one update of every landmark of a fresh bank."""
    ids = np.arange(g.points.shape[0], dtype=np.uint64)
    bank = make_filter(method, params)
    bank.initialize(ids, g.z[0], g.z[0], K_SIM, g.poses[0])
    t0 = time.perf_counter()
    bank.update(ids, g.z[1], K_SIM, g.poses[1])
    if method == "batch":  # the offline reference: its work is the solve at the track's end
        bank.mark_lost(ids)
    return time.perf_counter() - t0


def time_updates(method: str, landmarks: int, cfg: MonteCarloConfig, repeats: int = 5) -> float:
    """Microseconds per landmark update of ``method`` on one batch (best of ``repeats``)."""
    params, g = _timing_setup(method, landmarks, cfg)
    return min(_time_once(method, params, g) for _ in range(repeats)) / landmarks * 1e6


def time_all(cfg: MonteCarloConfig, repeats: int = 15) -> dict[str, float]:
    """Microseconds per update of every method, best of ``repeats`` taken round-robin.

    Round-robin so that a load on the machine slows every method alike; ``pf`` runs on
    at most 1,000 landmarks and 3 repeats (it costs hundreds of times more).
    """
    setups = {}
    for m in cfg.methods:
        n = min(cfg.timing_landmarks, 1000) if m == "pf" else cfg.timing_landmarks
        setups[m] = (n, *_timing_setup(m, n, cfg))
    best = dict.fromkeys(cfg.methods, math.inf)
    for k in range(repeats):
        for m, (n, params, g) in setups.items():
            if m == "pf" and k >= 3:
                continue
            best[m] = min(best[m], _time_once(m, params, g) / n * 1e6)
    return best


def replace_landmarks(cfg: MonteCarloConfig, landmarks: int) -> MonteCarloConfig:
    """``cfg`` with one group of ``landmarks`` landmarks."""
    from dataclasses import replace

    return replace(cfg, landmarks=landmarks, group_size=landmarks)


def run_monte_carlo(cfg: MonteCarloConfig) -> MonteCarloResult:
    """Every method in every setting on the same random scenes, plus the timing."""
    groups = make_groups(cfg, np.random.default_rng(cfg.seed))
    result = MonteCarloResult(cfg)
    timing = time_all(cfg)
    for setting in cfg.settings:
        for method in cfg.methods:
            s = run_setting(method, setting, groups, cfg)
            s.us_per_update = timing[method]
            result.scores.append(s)
    return result
