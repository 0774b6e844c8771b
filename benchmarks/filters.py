"""Landmark updates per second of every filter method, beside a filterpy EKF loop.

Usage::

    python benchmarks/filters.py [--sizes 100,1000,10000] [--repeats 7] [--json]

For each method of ``ratkf_cli.estimation.METHODS`` and each batch size ``N``: a bank of
``N`` landmarks is initialised undelayed (3 m on the ray, as ``ratkf run``) from one
camera, then updated with the images of a camera moving sideways (pixel noise 1 px, an
odometry covariance, so the pose-noise term is computed too), with the tracker drift of
``ratkf run`` (0.2 px/image: a per-landmark pixel variance) and without it (0). The figure is
``N / t`` for the best of ``--repeats`` timed ``LandmarkFilterBank.update`` calls (id
lookup, gather, the vectorised update and the scatter back: what the pipeline pays per
image), taken round the methods in a shuffled order so that a slow phase of the machine
costs them alike (pf in rounds of its own), and for the bare
:func:`ratkf_cli.estimation.update.batch_update` core.

The reference is a per-landmark Python loop over filterpy's ``ExtendedKalmanFilter`` on
the same data (``predict`` is not called: a static point), the loop everybody writes
first (its first ``--filterpy-limit`` points). A second reference, ``numpy-batched``, is
the plain stacked numpy EKF on the same data (``(N, 3, 3)`` matmuls and ``np.linalg.inv``
of the ``(N, 2, 2)`` innovation covariances). The issue quotes both (about 37,000 and
1.7 million updates/s on its machine), so together they say how fast this machine is.
Neither computes the pose noise, the tracker drift, the rational step, the gate or the
diagnostics that the banks do.

Ratios are measured in the same run, on one core (BLAS threads pinned to 1 before numpy
loads; the process is pinned to one CPU when the OS allows it). The references are timed
in the same shuffled rounds as the banks; a reference row's drift is that of the rounds
it was timed in (it models white pixel noise only). The rates are those of the best round;
``x filterpy`` and the cost ratios to rational are medians over the rounds of the ratio
within each round (a slow phase of the machine then costs both sides of a ratio alike).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ratkf_cli.estimation import METHODS, FilterParams, make_filter  # noqa: E402
from ratkf_cli.estimation.update import batch_update  # noqa: E402
from ratkf_cli.geometry.pose import CameraPose  # noqa: E402

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
#: every method the issue asks about; those not (yet) in METHODS are reported as missing
WANTED = ("ekf", "rational", "ukf", "idp", "idp-rational", "pf")
POSE_COV = np.diag([1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6])
#: methods timed in their own rounds, after the others (see :func:`bank_rates`)
TIMED_APART = ("pf",)


def pin_one_cpu() -> str:
    """Pin the process to one CPU; describe what was done."""
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    except (AttributeError, OSError):
        return "not pinned"


def camera(stamp_s: float, x: float) -> CameraPose:
    """A camera at ``(x, 0, 0)`` looking along world +z (optical frame = world axes)."""
    return CameraPose(
        stamp_ns=int(stamp_s * 1e9),
        rotation_wc=np.eye(3),
        center_w=np.array([x, 0.0, 0.0]),
        covariance=POSE_COV,
        pivot_w=np.array([x, 0.0, 0.0]),
    )


def project(points: np.ndarray, pose: CameraPose) -> np.ndarray:
    q = (points - pose.center_w) @ pose.rotation_wc
    uvw = q @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


class Scene:
    """``n`` true points 1.5–8 m ahead, their first sighting and the later images."""

    def __init__(self, n: int, frames: int, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        u = rng.uniform(40.0, 600.0, n)
        v = rng.uniform(40.0, 440.0, n)
        depth = rng.uniform(1.5, 8.0, n)
        self.truth = np.column_stack(
            [(u - 320.0) / 500.0 * depth, (v - 240.0) / 500.0 * depth, depth]
        )
        self.ids = np.arange(n, dtype=np.uint64)
        self.first = camera(0.0, 0.0)
        self.first_px = project(self.truth, self.first) + rng.normal(0.0, 1.0, (n, 2))
        self.poses = [camera(0.1 * (i + 1), 0.05 * (i + 1)) for i in range(frames)]
        self.obs = [project(self.truth, p) + rng.normal(0.0, 1.0, (n, 2)) for p in self.poses]


#: A timed call and the number of landmark updates it does.
Timed = tuple[Callable[[], object], int]


@dataclass(frozen=True)
class Timing:
    """What :func:`bank_rates` measured of one method or reference.

    Attributes:
        rate: landmark updates/s of the best round.
        core: updates/s of the best round of the bare ``batch_update`` core (NaN when not
            timed).
        per_update_s: seconds per landmark update in each round, in round order.
        apart: timed in rounds of its own (:data:`TIMED_APART`).
    """

    rate: float
    core: float
    per_update_s: list[float]
    apart: bool

    def times_faster_than(self, ref: Timing) -> float:
        """How many times faster than ``ref``: the median over the rounds of the ratio in
        the same round (the best rates' ratio when the two were not timed together)."""
        if self.apart or ref.apart:
            return self.rate / ref.rate
        return float(np.median(np.divide(ref.per_update_s, self.per_update_s)))


def bank_rates(
    methods: tuple[str, ...],
    scene: Scene,
    repeats: int,
    drift: float,
    references: dict[str, Timed],
) -> dict[str, Timing]:
    """The :class:`Timing` of every method and reference on ``scene``, by name.

    The timed calls go round the methods, the Cartesian core (``batch_update``, for ekf and
    rational) and the ``references`` (one call of each, ``repeats`` times), so a slow phase
    of the machine costs them alike and the ratios hold. The order is shuffled at every
    round (fixed seed), so no call always follows the same one (what ran before leaves the
    caches in its own state: 5-10 % on one update of ``N = 10⁴``). The methods in
    :data:`TIMED_APART` go round after the others: a pf update of ``N = 10⁴`` takes seconds
    and leaves the caches cold for whatever follows it. The core rate is NaN for the other
    methods and the references.
    """
    params = FilterParams(tracker_drift_px=drift)
    n = scene.ids.shape[0]
    banks: dict[str, list[Any]] = {}
    for method in methods:
        banks[method] = []
        for _ in range(repeats):
            bank = make_filter(method, params)
            bank.initialize(scene.ids, scene.first_px, scene.first_px, K, scene.first)
            bank.update(scene.ids, scene.obs[0], K, scene.poses[0])  # warm: leaves the init state
            banks[method].append(bank)
    calls: dict[str, Callable[[int], object]] = {}
    counts: dict[str, int] = {}
    for method in methods:
        calls[method] = lambda i, m=method: banks[m][i].update(
            scene.ids, scene.obs[1 + i % (len(scene.obs) - 1)], K, scene.poses[1]
        )
        counts[method] = n
        if method in ("ekf", "rational"):  # the Cartesian core shared by both
            table = banks[method][0].table(scene.ids)
            calls[f"{method}-core"] = lambda i, t=table, m=method: batch_update(
                t.positions_xyz,
                t.covariances,
                scene.obs[2],
                K,
                scene.poses[2],
                params,
                rational=m == "rational",
            )
            counts[f"{method}-core"] = n
    for name, (fn, count) in references.items():
        calls[name] = lambda i, fn=fn: fn()
        counts[name] = count
    times: dict[str, list[float]] = {name: [] for name in calls}
    rng = np.random.default_rng(0)
    apart = [m for m in methods if m in TIMED_APART]
    for group in ([name for name in calls if name not in apart], apart):
        for i in range(repeats):
            for name in rng.permutation(group).tolist():
                t0 = time.perf_counter()
                calls[name](i)
                times[name].append(time.perf_counter() - t0)
    nan = float("nan")
    return {
        name: Timing(
            rate=counts[name] / min(times[name]),
            core=counts[name] / min(times[f"{name}-core"]) if f"{name}-core" in times else nan,
            per_update_s=[t / counts[name] for t in times[name]],
            apart=name in apart,
        )
        for name in (*methods, *references)
    }


def filterpy_loop(scene: Scene, limit: int) -> Timed:
    """A per-landmark loop over filterpy's ExtendedKalmanFilter on the first ``limit`` points."""
    from filterpy.kalman import ExtendedKalmanFilter

    pose = scene.poses[1]
    R_wc, t = pose.rotation_wc, pose.center_w
    KR = K @ R_wc.T

    def hx(x: np.ndarray) -> np.ndarray:
        p = KR @ (x - t)
        return p[:2] / p[2]

    def jacobian(x: np.ndarray) -> np.ndarray:
        p = KR @ (x - t)
        h = p[:2] / p[2]
        return (KR[:2] - np.outer(h, KR[2])) / p[2]

    params = FilterParams()
    bank = make_filter("ekf", params)
    n = min(limit, scene.ids.shape[0])
    bank.initialize(scene.ids[:n], scene.first_px[:n], scene.first_px[:n], K, scene.first)
    table = bank.table(scene.ids[:n])
    filters = []
    for i in range(n):
        f = ExtendedKalmanFilter(dim_x=3, dim_z=2)
        f.x = table.positions_xyz[i].reshape(3, 1).copy()
        f.P = table.covariances[i].copy()
        f.R = np.eye(2) * params.pixel_sigma_px**2
        filters.append(f)
    z = scene.obs[1][:n]

    def loop() -> None:
        for f, zi in zip(filters, z, strict=True):
            f.update(
                zi.reshape(2, 1),
                lambda x: jacobian(x.ravel()),
                lambda x: hx(x.ravel()).reshape(2, 1),
            )

    return loop, n


def numpy_batched_step(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, pose: CameraPose, sigma_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """One plain stacked numpy EKF update of ``N`` points (the issue's batched-matmul version).

    Args:
        x: ``(N, 3)`` prior means, world frame, m.
        P: ``(N, 3, 3)`` prior covariances, m².
        z: ``(N, 2)`` observed pixels.
        pose: the camera (its covariance is not used).
        sigma_px: pixel noise, px.

    Returns:
        ``(x⁺ (N, 3), P⁺ (N, 3, 3))``: ``H`` ``(N, 2, 3)``, ``S = H P Hᵀ + σ² I``,
        ``G = P Hᵀ S⁻¹``, ``x + G (z − h)`` and ``P − G H P``, one numpy call per product on
        the stacks.
    """
    KR = K @ pose.rotation_wc.T
    p = (x - pose.center_w) @ KR.T
    h = p[:, :2] / p[:, 2:3]
    H = (KR[None, :2] - h[:, :, None] * KR[None, 2:3]) / p[:, 2, None, None]
    PHt = P @ H.transpose(0, 2, 1)
    G = PHt @ np.linalg.inv(H @ PHt + np.eye(2) * sigma_px**2)
    return x + (G @ (z - h)[:, :, None])[:, :, 0], P - G @ (H @ P)


def numpy_batched_call(scene: Scene) -> Timed:
    """:func:`numpy_batched_step` on the data of :func:`filterpy_loop`, all ``N`` points."""
    params = FilterParams()
    bank = make_filter("ekf", params)
    bank.initialize(scene.ids, scene.first_px, scene.first_px, K, scene.first)
    table = bank.table(scene.ids)
    x, P, z = table.positions_xyz, table.covariances, scene.obs[1]
    sigma = float(params.pixel_sigma_px)
    return (lambda: numpy_batched_step(x, P, z, scene.poses[1], sigma)), x.shape[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="100,1000,10000")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--filterpy-limit", type=int, default=2000, help="landmarks in its loop")
    parser.add_argument(
        "--drifts",
        default="0.2,0",
        help="tracker drifts (px/image) to measure; 0.2 is the default of ratkf run, 0 = "
        "white pixel noise only (FilterParams' default)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    drifts = [float(d) for d in args.drifts.split(",")]
    pinned = pin_one_cpu()
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, {pinned}, "
        f"numpy {np.__version__}, python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d')}"
    )
    for method in WANTED:
        if method not in METHODS:
            print(f"# {method}: not in METHODS yet, skipped")
    results: dict[str, dict[str, float]] = {}
    print(
        f"{'method':<14}{'N':>7}{'drift':>7}{'bank upd/s':>14}{'core upd/s':>14}{'x filterpy':>12}"
    )
    largest: dict[float, dict[str, Timing]] = {}  # per drift, at the largest N
    for n in sizes:
        scene = Scene(n, frames=args.repeats + 2)
        references = {
            "filterpy": filterpy_loop(scene, args.filterpy_limit),
            "numpy-batched": numpy_batched_call(scene),
        }
        for drift in drifts:
            timings = bank_rates(tuple(METHODS), scene, args.repeats, drift, references)
            if n == max(sizes):
                largest[drift] = timings
            ref = timings["filterpy"]
            for name in (*references, *METHODS):
                timing = timings[name]
                key = name if drift == drifts[0] else f"{name}@drift={drift:g}"
                results.setdefault(key, {})[str(n)] = timing.rate
                times = timing.times_faster_than(ref)
                results.setdefault(f"{key}-x-filterpy", {})[str(n)] = times
                if name in METHODS:
                    results.setdefault(f"{key}-core", {})[str(n)] = timing.core
                label = "filterpy-loop" if name == "filterpy" else name
                core = timing.core
                core_txt = f"{core:>14,.0f}" if np.isfinite(core) else f"{'':>14}"
                print(f"{label:<14}{n:>7}{drift:>7g}{timing.rate:>14,.0f}{core_txt}{times:>12.1f}")
    big = str(max(sizes))
    if "rational" in results:
        for drift in drifts:
            sfx = "" if drift == drifts[0] else f"@drift={drift:g}"
            for method in METHODS:
                if method != "rational":
                    # per update: method / rational = how many times faster rational is
                    cost = largest[drift]["rational"].times_faster_than(largest[drift][method])
                    results.setdefault(f"{method}{sfx}-cost-x-rational", {})[big] = cost
                    print(
                        f"# {method}: {cost:.2f} x rational's cost per update at N={big}, "
                        f"drift {drift:g}"
                    )
            ref, plain = results[f"filterpy{sfx}"][big], results[f"numpy-batched{sfx}"][big]
            times = results[f"rational{sfx}-x-filterpy"][big]
            over_plain = largest[drift]["rational"].times_faster_than(
                largest[drift]["numpy-batched"]
            )
            print(
                f"# rounds at drift {drift:g}, N={big}: filterpy {ref:,.0f}/s and numpy-batched "
                f"{plain / 1e6:.2f} M/s (the issue's machine: 37,000/s and 1.7 M/s); rational "
                f"{times:.0f} x filterpy, {over_plain:.2f} x numpy-batched"
            )
    if args.json:
        print(json.dumps(results, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
