"""Time of ``batch`` (the offline multi-view least-squares reference) on many landmarks.

Usage: python benchmarks/offline.py [--landmarks N] [--sightings S] [--repeats R]

Builds ``N`` landmarks seen ``S`` times each by a camera moving 2 m sideways (depths 3 to
10 m, 1 px pixel noise), then times, best and median of ``R`` rounds taken in turn:

- ``solve``: :func:`ratkf_cli.estimation.offline.solve_landmarks` on every sighting at
  once, without and with a pose covariance (2 mm, 0.1°, and pixels seen from poses off
  by that much; 2 reweighting passes);
- ``bank``: the ``batch`` bank as ``ratkf run`` drives it (``initialize``, ``S − 1``
  ``update`` calls, ``mark_lost`` of every track at the end, which solves them all);
- ``bank+tails``: the same with ``ratkf run``'s default noise model: tracker drift
  0.2 px/image, the drift as a consider parameter and the residual variance factor.

It prints the seconds, the solver's iterations, and a check that the answers are right
(median error, ANEES = mean NEES: 3 for a consistent estimate; converged fraction). With the pose
covariance the pose errors are one draw per camera, shared by every landmark, so that
ANEES is one sample of the pose noise, not an average over it.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ratkf_cli.estimation import FilterParams, make_filter  # noqa: E402
from ratkf_cli.estimation.offline import Cameras, Sightings, solve_landmarks  # noqa: E402
from ratkf_cli.geometry.pose import CameraPose  # noqa: E402

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
POSE_COV = np.diag([4e-6] * 3 + [3e-6] * 3)


def scene(n: int, views: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Points ``(n, 3)``, camera rotations ``(views, 3, 3)`` and centres, noisy pixels."""
    rng = np.random.default_rng(seed)
    R = Rotation.from_euler("xyz", rng.normal(scale=0.02, size=(views, 3))).as_matrix()
    t = np.column_stack([np.linspace(0, 2, views), rng.normal(scale=0.05, size=(views, 2))])
    X = np.column_stack([rng.uniform(-3, 5, n), rng.uniform(-2, 2, n), rng.uniform(3, 10, n)])
    KR = np.einsum("ij,ckj->cik", K, R)
    lm = np.repeat(np.arange(n), views)
    cam = np.tile(np.arange(views), n)
    ND = np.einsum("sij,sj->si", KR[cam], X[lm] - t[cam])
    z = ND[:, :2] / ND[:, 2:3] + rng.standard_normal((n * views, 2))
    # the same, seen from poses off by the pose noise (for the run with a pose covariance)
    d = rng.multivariate_normal(np.zeros(6), POSE_COV, size=views)
    R_off = Rotation.from_rotvec(d[:, 3:]).as_matrix() @ R  # R' = exp(δθ) R, pivot = t
    KR_off = np.einsum("ij,ckj->cik", K, R_off)
    ND = np.einsum("sij,sj->si", KR_off[cam], X[lm] - (t + d[:, :3])[cam])
    z_pose = ND[:, :2] / ND[:, 2:3] + rng.standard_normal((n * views, 2))
    return {"X": X, "R": R, "t": t, "KR": KR, "lm": lm, "cam": cam, "z": z, "z_pose": z_pose}


def time_solve(sc: dict[str, np.ndarray], with_cov: bool) -> tuple[float, str]:
    """Seconds of one :func:`solve_landmarks` and a check of its answer."""
    n, views = sc["X"].shape[0], sc["t"].shape[0]
    cams = Cameras(
        KR=sc["KR"],
        center_w=sc["t"],
        pose_cov=np.broadcast_to(POSE_COV, (views, 6, 6)).copy() if with_cov else None,
        pivot_w=sc["t"],
    )
    z = sc["z_pose"] if with_cov else sc["z"]
    s = Sightings(sc["lm"], sc["cam"], z, np.ones(sc["lm"].shape[0]))
    fb = np.tile([0.0, 0.0, 3.0], (n, 1))
    fc = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    t0 = time.perf_counter()
    sol = solve_landmarks(n, s, cams, fb, fc)
    dt = time.perf_counter() - t0
    d = sol.positions_xyz - sc["X"]
    ok = sol.converged
    nees = np.einsum("ni,nij,nj->n", d[ok], np.linalg.inv(sol.covariances[ok]), d[ok])
    check = (
        f"iterations {sol.iterations}, converged {ok.mean():.4f}, median error "
        f"{100 * np.median(np.linalg.norm(d[ok], axis=1)):.2f} cm, ANEES {nees.mean():.2f}"
    )
    return dt, check


def time_bank(sc: dict[str, np.ndarray], tails: bool = False) -> float:
    """Seconds of the ``batch`` bank over the whole scene (sightings in, solve at the end);
    ``tails``: with ``ratkf run``'s drift, consider drift and residual factor."""
    n, views = sc["X"].shape[0], sc["t"].shape[0]
    extra = {"tracker_drift_px": 0.2, "drift_consider": True, "residual_scaling": True}
    bank = make_filter("batch", FilterParams(gate_nis=None, **(extra if tails else {})))
    ids = np.arange(n, dtype=np.uint64)
    z = sc["z"].reshape(n, views, 2)
    t0 = time.perf_counter()
    for k in range(views):
        pose = CameraPose(k, sc["R"][k], sc["t"][k], None, sc["t"][k])
        if k == 0:
            bank.initialize(ids, z[:, 0], z[:, 0], K, pose)
        else:
            bank.update(ids, z[:, k], K, pose)
    bank.mark_lost(ids)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--landmarks", type=int, default=10_000)
    ap.add_argument("--sightings", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    sc = scene(args.landmarks, args.sightings)
    runs: dict[str, list[float]] = {
        "solve": [],
        "solve+pose-cov": [],
        "bank": [],
        "bank+tails": [],
    }
    checks: dict[str, str] = {}
    for _ in range(args.repeats):  # in turn, so that a load on the machine hits all alike
        dt, checks["solve"] = time_solve(sc, with_cov=False)
        runs["solve"].append(dt)
        dt, checks["solve+pose-cov"] = time_solve(sc, with_cov=True)
        runs["solve+pose-cov"].append(dt)
        runs["bank"].append(time_bank(sc))
        runs["bank+tails"].append(time_bank(sc, tails=True))
    print(
        f"# batch: {args.landmarks} landmarks x {args.sightings} sightings, "
        f"best / median of {args.repeats} rounds"
    )
    print(f"{'what':<16} {'best s':>8} {'median s':>9}  check")
    for name, times in runs.items():
        print(
            f"{name:<16} {min(times):8.3f} {statistics.median(times):9.3f}  {checks.get(name, '')}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
