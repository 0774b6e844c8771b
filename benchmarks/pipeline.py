"""``ratkf run`` against the bare loop (read + decode + KLT), frames per second and ratio.

Usage::

    python benchmarks/pipeline.py [LOG] [--repeats 3] [--init-depth 10]

``LOG`` defaults to the bundled ``sample_logs/corridor.mcap`` (100 images, 640x480 JPEG).
The bare loop is what anybody writing their own loop cannot avoid: the same reader
(``open_log``) reading every message, decoding each image the same way
(``adapters.gray_from_image``) and the same KLT tracker (``FeatureTracker``, same
settings); no pose synchronisation, no filter, no writing. Against it, ``ratkf run``
(:func:`ratkf_cli.pipeline.run`, every output topic on, input topics copied, zstd chunks,
every option at ``ratkf run``'s default)
with 1, 2 and 4 methods taken from ``METHODS`` (rational first); the last lines give the
one-method run's ratio to the bare loop and what each extra method adds, as a fraction of
the one-method run. Each configuration is run
``--repeats`` times, interleaved, and the best wall time is kept; the ratios come from
the same run. A second table times the serialisation of one large map (``--map-size``
landmarks, default 10,000): each vectorised encoder of ``ratkf_cli.output.cdr`` beside the
rosbags reference (build the message objects + ``serialize_cdr``), and a whole
``OutputWriter.write_frame`` carrying that map as one ``/map`` message.

The machine's load (``os.getloadavg``, 1-minute) is printed before and after every
round. ``--threads`` then runs the bare loop and the one-method ``ratkf run`` once more
each while sampling the CPU time of every thread of the process (``/proc/self/task``,
Python threads by name, OpenCV's and other native threads together): where the time goes.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "output"))  # the rosbags reference builders

import reference_messages as refmsgs  # noqa: E402

from ratkf_cli.cli.run import JOB_OPTION_NAMES, build_run_config  # noqa: E402
from ratkf_cli.cli.run import run as run_command  # noqa: E402
from ratkf_cli.config import RunConfig  # noqa: E402
from ratkf_cli.estimation import METHODS  # noqa: E402
from ratkf_cli.estimation.records import FrameCounts, LandmarkTable, UpdateBatch  # noqa: E402
from ratkf_cli.geometry.pose import CameraPose  # noqa: E402
from ratkf_cli.logio import adapters  # noqa: E402
from ratkf_cli.logio.reader import open_log  # noqa: E402
from ratkf_cli.logio.topics import select_topics  # noqa: E402
from ratkf_cli.output import cdr, ellipsoids, output_typestore  # noqa: E402
from ratkf_cli.output.writer import FrameOutput, MethodFrame, OutputWriter, TrackOverlay  # noqa: E402
from ratkf_cli.pipeline import run  # noqa: E402
from ratkf_cli.tracking.klt import FeatureTracker, TrackerParams  # noqa: E402

#: preferred order of the methods added one by one
ORDER = ("rational", "ekf", "idp-rational", "ukf", "idp", "pf")


def bare_loop(path: Path) -> tuple[int, float, float]:
    """``(images, wall seconds, CPU seconds)`` of read + decode + track over the log."""
    t0, c0 = time.perf_counter(), time.process_time()
    images = 0
    with open_log(path) as log:
        topics = select_topics(log.topics(), str(path))
        tracker = None
        for raw in log.messages(None):  # every message, as `ratkf run` copying the input
            if raw.topic == topics.camera_info_topic and tracker is None:
                camera = adapters.camera_model_from_info(log.decode(raw))
                tracker = FeatureTracker(camera, TrackerParams())
            elif raw.topic == topics.image_topic and tracker is not None:
                gray = adapters.gray_from_image(log.decode(raw))
                tracker.track(gray)
                images += 1
    return images, time.perf_counter() - t0, time.process_time() - c0


def run_config(path: Path, out: Path, methods: tuple[str, ...], init_depth: float) -> RunConfig:
    """The configuration of ``ratkf run PATH -o OUT --init-depth D --method M...``: every
    other option at the command's own default (the covariance tail terms on)."""
    args = [str(path), "-o", str(out), "--force", "--init-depth", repr(init_depth)]
    args += [f"--method={m}" for m in methods]
    with run_command.make_context("run", args) as ctx:
        options = {name: ctx.params[name] for name in JOB_OPTION_NAMES}
    return build_run_config(path, out, force=True, **options)


def ratkf_run(
    path: Path, out: Path, methods: tuple[str, ...], init_depth: float
) -> tuple[int, float, float]:
    """``(images, wall s, CPU s)`` of a whole ``ratkf run`` (every output, input copied)."""
    config = run_config(path, out, methods, init_depth)
    t0, c0 = time.perf_counter(), time.process_time()
    summary = run(config)
    return summary.images_processed, time.perf_counter() - t0, time.process_time() - c0


def _random_table(rng: np.random.Generator, n: int) -> LandmarkTable:
    a = rng.normal(size=(n, 3, 3)) * 0.3
    return LandmarkTable(
        ids=np.arange(n, dtype=np.uint64),
        positions_xyz=rng.normal(0.0, 5.0, (n, 3)),
        covariances=a @ a.transpose(0, 2, 1) + 1e-3 * np.eye(3),
        status=rng.integers(0, 3, n).astype(np.uint8),
        sightings=rng.integers(1, 50, n).astype(np.uint32),
        updates=rng.integers(0, 50, n).astype(np.uint32),
        first_stamp_ns=rng.integers(1.7e18, 1.8e18, n).astype(np.int64),
        first_uv=rng.uniform(0, 640, (n, 2)).astype(np.float32),
        last_r=rng.uniform(0.1, 1.0, n),
        nis=rng.exponential(2.0, n),
    )


def _best_ms(fn: Callable[[], object], repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def serialisation_table(n: int, tmp: Path) -> None:
    """Milliseconds to serialise an ``n``-landmark map, fast path beside rosbags."""
    ts = output_typestore()
    rng = np.random.default_rng(0)
    table = _random_table(rng, n)
    keep = np.ones(n, dtype=bool)
    eig, quat, sigma = ellipsoids.ellipsoid_geometry(table.covariances)
    batch = UpdateBatch(
        landmark_ids=table.ids[:300],
        innovation=rng.normal(size=(300, 2)),
        nis=rng.exponential(2.0, 300),
        r_dims=np.ones((300, 2)),
        r=np.ones(300),
        depth_before=np.ones(300),
        depth_after=np.ones(300),
        sigma_depth=np.ones(300),
        flags=np.zeros(300, dtype=np.uint8),
    )
    counts = FrameCounts(300, 0, 300, 0, 0, 0, 1.0, 1.0)
    raw = rng.uniform(0, 640, (300, 2)).astype(np.float32)
    tails = (raw[:, None] + rng.normal(0, 2, (300, 10, 2))).astype(np.float32)
    new = np.zeros(300, dtype=bool)
    st = 1_700_000_000_000_000_000

    def ref(build: Callable[[], Any], msgtype: str) -> Callable[[], object]:
        return lambda: ts.serialize_cdr(build(), msgtype)

    rows = [
        (
            f"LandmarkArray ({n})",
            lambda: cdr.landmark_array_cdr(ts, st, "odom", "rational", table, keep),
            ref(
                lambda: refmsgs.landmark_array(ts, st, "odom", "rational", table, keep)[0],
                "ratkf_msgs/msg/LandmarkArray",
            ),
        ),
        (
            f"MarkerArray ({n} + 1)",
            lambda: cdr.ellipsoid_markers_cdr(ts, st, "odom", "rational", table, keep, eig, quat),
            ref(
                lambda: refmsgs.ellipsoid_markers(
                    ts, st, "odom", "rational", table, keep, eig, quat
                ),
                "visualization_msgs/msg/MarkerArray",
            ),
        ),
        (
            "FrameDiagnostics (300 updates)",
            lambda: cdr.frame_diagnostics_cdr(ts, st, "cam", "rational", counts, batch),
            ref(
                lambda: refmsgs.frame_diagnostics(ts, st, "cam", "rational", counts, batch)[0],
                "ratkf_msgs/msg/FrameDiagnostics",
            ),
        ),
        (
            "ImageAnnotations (300 tracks)",
            lambda: cdr.track_annotations_cdr(ts, st, table.ids[:300], raw, tails, new),
            ref(
                lambda: refmsgs.track_annotations(ts, st, table.ids[:300], raw, tails, new)[0],
                "foxglove_msgs/msg/ImageAnnotations",
            ),
        ),
    ]
    print(f"{'serialise':<34}{'fast ms':>9}{'rosbags ms':>12}{'x':>7}")
    for name, fast, slow in rows:
        f, r = _best_ms(fast, 5), _best_ms(slow, 2)
        print(f"{name:<34}{f:>9.2f}{r:>12.1f}{r / f:>7.0f}")
    print(
        f"{f'ellipsoid_geometry ({n})':<34}"
        f"{_best_ms(lambda: ellipsoids.ellipsoid_geometry(table.covariances)):>9.2f}"
    )
    cloud_msg = refmsgs.cloud(ts, st, "odom", table, keep, sigma)[0]
    cloud_ms = _best_ms(lambda: ts.serialize_cdr(cloud_msg, "sensor_msgs/msg/PointCloud2"))
    print(f"{f'PointCloud2 ({n}, rosbags)':<34}{cloud_ms:>9.2f}")
    pose = CameraPose(st, np.eye(3), np.zeros(3), None, np.zeros(3))
    frame = FrameOutput(
        stamp_ns=st,
        world_frame="odom",
        camera_frame="cam",
        image_topic="/image",
        pose=pose,
        tracks=TrackOverlay(table.ids[:300], raw, tails, new),
        methods=[MethodFrame("rational", _random_table(rng, 300), batch, counts, table)],
    )
    # a fresh writer each time, its channels registered by a first frame with another map
    warm_up = dataclasses.replace(
        frame, methods=[dataclasses.replace(frame.methods[0], map=_random_table(rng, 300))]
    )
    best = float("inf")
    for _ in range(3):
        with OutputWriter(tmp / "frame.mcap", metadata={}, force=True) as writer:
            writer.write_frame(warm_up)
            t0 = time.perf_counter()
            writer.write_frame(frame)
            best = min(best, time.perf_counter() - t0)
    print(f"{f'write_frame with a {n} map part':<34}{best * 1e3:>9.2f}")
    with OutputWriter(tmp / "frame.mcap", metadata={}, force=True) as writer:
        writer.write_frame(frame)
        ms = _best_ms(lambda: writer.write_frame(frame))
    print(f"{f'write_frame, the same {n} part again':<34}{ms:>9.2f}")


def _task_cpu_s() -> dict[int, float]:
    """CPU seconds (user + system) of every thread of this process, by native thread id."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the thread ended meanwhile
        out[int(tid)] = (int(fields[11]) + int(fields[12])) / tick
    return out


def thread_profile(fn: Callable[[], object]) -> tuple[float, dict[str, float]]:
    """``(wall s, {thread: CPU s})`` of ``fn()``: the CPU time each thread spent in it,
    sampled every 20 ms (a thread that ends loses at most its last 20 ms)."""
    names: dict[int, str] = {}
    last: dict[int, float] = {}
    before = _task_cpu_s()
    stop = threading.Event()

    def sample() -> None:
        while True:
            for t in threading.enumerate():
                if t.native_id is not None:
                    names.setdefault(t.native_id, t.name)
            last.update(_task_cpu_s())
            if stop.wait(0.02):
                return

    monitor = threading.Thread(target=sample, name="profile-monitor")
    monitor.start()
    t0 = time.perf_counter()
    fn()
    wall = time.perf_counter() - t0
    stop.set()
    monitor.join()
    per: dict[str, float] = {}
    for tid, cpu in last.items():
        name = names.get(tid, "native (OpenCV, BLAS)")
        if name == "profile-monitor":
            continue
        name = name.rstrip("_0123456789") if name.startswith("ratkf-") else name
        per[name] = per.get(name, 0.0) + cpu - before.get(tid, 0.0)
    return wall, per


def print_thread_profiles(log: Path, out: Path, init_depth: float) -> None:
    """The per-thread CPU time of the bare loop and of a one-method ``ratkf run``."""
    print(f"# load {os.getloadavg()[0]:.2f}: CPU seconds per thread, one run each")
    for name, fn in (
        ("bare", lambda: bare_loop(log)),
        ("rational", lambda: ratkf_run(log, out, ("rational",), init_depth)),
    ):
        wall, per = thread_profile(fn)
        total = sum(per.values())
        listed = ", ".join(
            f"{t} {cpu:.2f}" for t, cpu in sorted(per.items(), key=lambda kv: -kv[1])
        )
        print(
            f"{name:<10} wall {wall:6.2f} s, CPU {total:6.2f} s ({total / wall:.2f} cores): "
            f"{listed}"
        )


def method_sets() -> list[tuple[str, ...]]:
    ordered = [m for m in ORDER if m in METHODS] + [m for m in METHODS if m not in ORDER]
    sets = []
    for k in (1, 2, 4):
        if len(ordered) >= k:
            sets.append(tuple(ordered[:k]))
        else:
            print(f"# {k} methods: only {len(ordered)} in METHODS, skipped")
    return sets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", type=Path, default=ROOT / "sample_logs/corridor.mcap")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--init-depth", type=float, default=3.0)
    parser.add_argument("--map-size", type=int, default=10_000)
    parser.add_argument("--threads", action="store_true", help="also a CPU profile by thread")
    args = parser.parse_args()
    print(
        f"# {platform.machine()}, {os.cpu_count()} CPUs, numpy {np.__version__}, "
        f"python {platform.python_version()}, {time.strftime('%Y-%m-%d')}, log {args.log}"
    )
    sets = method_sets()
    best: dict[str, list[float]] = {}  # name -> [images, best wall s, best CPU s]
    rounds: dict[str, list[float]] = {}  # name -> wall s of each round
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.mcap"
        ratkf_run(args.log, out, ("rational",), args.init_depth)  # warm caches and imports
        for k in range(args.repeats):
            print(f"# round {k + 1}: load {os.getloadavg()[0]:.2f}", flush=True)
            for name, fn in [("bare", lambda: bare_loop(args.log))] + [
                ("+".join(s), lambda s=s: ratkf_run(args.log, out, s, args.init_depth))
                for s in sets
            ]:
                images, wall, cpu = fn()
                entry = best.setdefault(name, [images, wall, cpu])
                entry[1], entry[2] = min(entry[1], wall), min(entry[2], cpu)
                rounds.setdefault(name, []).append(wall)
        size_mb = out.stat().st_size / 1e6
        print(f"# after the rounds: load {os.getloadavg()[0]:.2f}")
        if args.threads:
            print_thread_profiles(args.log, out, args.init_depth)
        serialisation_table(args.map_size, Path(tmp))
    # CPU time (this process, every thread) is the steadier figure on a shared machine
    _, bare_wall, bare_cpu = best["bare"]
    print(f"{'run':<36}{'images':>7}{'wall s':>8}{'fps':>7}{'x bare':>8}{'CPU s':>8}{'x bare':>8}")
    previous = None
    for name, (images, wall, cpu) in best.items():
        extra = "" if previous is None or name == "bare" else f"  (+{cpu / previous - 1:.1%} CPU)"
        print(
            f"{name:<36}{int(images):>7}{wall:>8.2f}{images / wall:>7.1f}{wall / bare_wall:>8.2f}"
            f"{cpu:>8.2f}{cpu / bare_cpu:>8.2f}{extra}"
        )
        if name != "bare":
            previous = cpu
    print(f"# output of the last run: {size_mb:.1f} MB")
    # A shared machine has slow phases longer than one run: the ratio of the runs of one
    # round (run one after the other) is steadier than the ratio of the best runs.
    per_round = {
        name: float(np.median(np.array(walls) / np.array(rounds["bare"])))
        for name, walls in rounds.items()
        if name != "bare"
    }
    listed = ", ".join(f"{name} {ratio:.2f}" for name, ratio in per_round.items())
    print(f"# median over the rounds of wall / the same round's bare wall: {listed}")
    names = [name for name in rounds if name != "bare"]
    first = names[0]
    one = np.array(rounds[first])
    print(
        f"# {first}: {best[first][1] / bare_wall:.2f} x the bare loop's wall time (best runs), "
        f"{per_round[first]:.2f} x (median of the rounds), {best[first][2] / bare_cpu:.2f} x "
        "its CPU time"
    )
    for name in names[1:]:
        extra = name.count("+")
        added = (float(np.median(np.array(rounds[name]) / one)) - 1.0) / extra
        best_added = (best[name][1] / best[first][1] - 1.0) / extra
        print(
            f"# {name}: each of the {extra} extra methods adds {added:+.1%} of the {first} "
            f"run's wall time (median of the rounds; best runs: {best_added:+.1%})"
        )


if __name__ == "__main__":
    main()
