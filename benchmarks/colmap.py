"""ratkf against COLMAP with the same poses: landmarks, error / depth, wall time (issue 25).

COLMAP is what a robotics engineer would use instead for a map from a log with known
poses: SIFT features (``pycolmap.extract_features``), sequential matching
(``match_sequential``, overlap 10) and triangulation with the poses held fixed plus
point-only bundle adjustment (``triangulate_points``), all at pycolmap's defaults on the
CPU. Both tools get the same JPEG images, the same camera calibration (the log's
CameraInfo) and the same camera poses (the log's own noisy odometry, as ``ratkf run``
places the camera: the run output's camera track); both are scored against the same
ground truth (the simulator's scene, ray cast from the true camera pose through a
landmark's first sighting: ``ratkf eval``'s ``scene`` truth).

Figures per tool: landmarks seen at least 6 times (COLMAP: track length >= 6; ratkf:
``sightings >= 6`` in the final map, and for the offline methods ``batch`` / ``refined``
only the landmarks whose solve converged, ``updates > 0``), the median and 90th
percentile of error / depth over them, and the wall time (COLMAP: its three steps;
ratkf: the whole ``ratkf run`` with all outputs, process start included).

pycolmap is a benchmark dependency only (the ``bench`` extra), never a runtime one::

    pip install 'ratkf[bench]'        # or: pip install pycolmap==4.2.1

Usage, from the repository root::

    python benchmarks/colmap.py                       # bundled corridor + a second log
    python benchmarks/colmap.py --cache /tmp/colmap   # COLMAP runs once per log, then cached
    python benchmarks/colmap.py --ratkf "rational" --ratkf "refined|--max-features 1000"

COLMAP runs once per log and its result is cached (``--cache``, keyed by the log's bytes
and the pycolmap version); every ``ratkf`` configuration runs ``--repeats`` times and the
best wall time is kept. The machine's load average is printed beside the timings.

Pixel convention: COLMAP puts the centre of the top-left pixel at (0.5, 0.5), ROS
(CameraInfo, ratkf) at (0, 0); the principal point goes to COLMAP with +0.5 and COLMAP's
keypoints come back with -0.5.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from ratkf_cli.evaluation.output_log import read_run_output  # noqa: E402
from ratkf_cli.geometry.camera import CameraModel  # noqa: E402
from ratkf_cli.simulate.truth import SceneTruth  # noqa: E402

#: A landmark counts when it was seen at least this many times (the issue's figure).
MIN_SIGHTINGS = 6
#: Methods whose final map holds landmarks that were not solved (``updates == 0``).
OFFLINE_METHODS = ("batch", "refined")
#: ratkf configurations run by default: ``label|extra ratkf run arguments``.
DEFAULT_RATKF = (
    "rational|--method rational",
    "rational+refined|--method rational --method refined",
    "rational+refined 4000|--method rational --method refined --max-features 4000",
    "rational+refined 4000 reid|--method rational --method refined --max-features 4000 "
    "--reidentify 5",
)
INSTALL_HINT = "pycolmap is missing: pip install 'ratkf[bench]' (or pip install pycolmap)"


@dataclass(frozen=True)
class MapFigures:
    """One map's figures: landmarks seen >= 6 times, error / depth quantiles, wall s."""

    tool: str
    landmarks: int
    median_rel: float
    p90_rel: float
    wall_s: float

    def row(self, ref: MapFigures | None) -> str:
        """A table row; with ``ref`` (COLMAP) the ratios to it."""
        text = (
            f"| {self.tool} | {self.landmarks:,} | {100 * self.median_rel:.2f} % | "
            f"{100 * self.p90_rel:.2f} % | {self.wall_s:.1f} s |"
        )
        if ref is None:
            return text + " | | |"
        return text + (
            f" {self.landmarks / ref.landmarks:.2f} | {self.median_rel / ref.median_rel:.2f} | "
            f"{self.wall_s / ref.wall_s:.3f} |"
        )


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.1f} (1 min) / {five:.1f} (5 min) on {os.cpu_count()} CPUs"


def _quantiles(rel: np.ndarray) -> tuple[float, float]:
    rel = rel[np.isfinite(rel)]
    if rel.size == 0:
        return float("nan"), float("nan")
    return float(np.median(rel)), float(np.quantile(rel, 0.9))


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


# ----------------------------------------------------------------------------- ratkf
def run_ratkf(
    log: Path, out: Path, args: list[str], repeats: int, root: Path = ROOT
) -> float | None:
    """Best wall time (s) of ``ratkf run LOG -o OUT ARGS`` (all outputs) over ``repeats``,
    with the ``ratkf_cli`` of ``root`` (this checkout, or ``--baseline``: ``None`` when
    that one fails, e.g. on an option it does not have)."""
    cmd = [
        sys.executable,
        "-m",
        "ratkf_cli",
        "run",
        str(log.resolve()),
        "-o",
        str(out.resolve()),
        "--force",
        "-q",
    ]
    env = {**os.environ, "PYTHONPATH": str(root)}
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        # from root: ``python -m`` imports the package of its working directory first
        done = subprocess.run([*cmd, *args], check=root == ROOT, env=env, cwd=root)
        if done.returncode:  # a baseline without this configuration's options
            return None
        best = min(best, time.perf_counter() - t0)
    return best


def ratkf_figures(out: Path, truth: SceneTruth, label: str, wall_s: float) -> list[MapFigures]:
    """Figures of every method's final map in a run output."""
    run = read_run_output(out)
    figures = []
    for name, m in run.methods.items():
        t = m.final_map
        keep = t.sightings >= MIN_SIGHTINGS
        if name in OFFLINE_METHODS:
            keep &= t.updates > 0
        stamps, uv = t.first_stamp_ns[keep], t.first_uv[keep].astype(np.float64)
        known = np.isin(stamps, truth.image_stamps_ns)
        true_w = np.full((stamps.size, 3), np.nan)
        depth = np.full(stamps.size, np.nan)
        true_w[known] = truth.true_points(stamps[known], uv[known])
        depth[known] = truth.true_depths(stamps[known], uv[known])
        err = np.linalg.norm(t.positions_xyz[keep] - true_w, axis=1)
        med, p90 = _quantiles(err / depth)
        figures.append(MapFigures(f"ratkf {label}: {name}", int(keep.sum()), med, p90, wall_s))
    return figures


# ----------------------------------------------------------------------------- COLMAP
_COLMAP_MODELS = {"plumb_bob": "FULL_OPENCV", "rational_polynomial": "FULL_OPENCV"}


def colmap_camera(cam: CameraModel) -> tuple[str, list[float]]:
    """COLMAP model name and parameters of a ROS camera (principal point + 0.5 px)."""
    K, D = cam.K, list(cam.D)
    pinhole = [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5]
    if cam.distortion_model == "equidistant":
        return "OPENCV_FISHEYE", pinhole + (D + [0.0] * 4)[:4]
    if cam.distortion_model not in _COLMAP_MODELS:
        raise SystemExit(f"Error: no COLMAP model for distortion {cam.distortion_model!r}")
    return "FULL_OPENCV", pinhole + (D + [0.0] * 8)[:8]


def export_images(log: Path, topic: str, stamps_ns: np.ndarray, folder: Path) -> list[str]:
    """Write the log's JPEG images at ``stamps_ns`` as files; their names, in stamp order."""
    from mcap_ros2.reader import read_ros2_messages

    folder.mkdir(parents=True, exist_ok=True)
    wanted = set(int(s) for s in stamps_ns)
    names = {}
    for msg in read_ros2_messages(str(log), topics=[topic]):
        st = msg.ros_msg.header.stamp
        ns = int(st.sec) * 1_000_000_000 + int(st.nanosec)
        if ns in wanted:
            name = f"{ns}.jpg"
            (folder / name).write_bytes(bytes(msg.ros_msg.data))
            names[ns] = name
    return [names[s] for s in sorted(names)]


def run_colmap(log: Path, ref_out: Path, work: Path) -> tuple[dict, float]:
    """COLMAP's three steps on the log with the run's camera poses.

    Returns:
        ``{"first_stamp_ns", "first_uv", "xyz", "track_length"}`` lists per 3-D point
        (first observation = the earliest image; uv in ROS pixels) and the wall time, s.
    """
    try:
        import pycolmap
    except ImportError:
        raise SystemExit(f"Error: {INSTALL_HINT}") from None
    from scipy.spatial.transform import Rotation

    run = read_run_output(ref_out)
    cam, track = run.camera_model, run.camera_track
    if cam is None:
        raise SystemExit(f"Error: {ref_out}: no CameraInfo in the output")
    topic = str(run.config.get("camera_topic") or "/camera/image_raw/compressed")
    images = work / "images"
    names = export_images(log, topic, track.stamps_ns, images)
    model, params = colmap_camera(cam)
    db = work / "database.db"
    db.unlink(missing_ok=True)
    reader = pycolmap.ImageReaderOptions(
        camera_model=model, camera_params=",".join(f"{p:.10g}" for p in params)
    )
    t0 = time.perf_counter()
    pycolmap.extract_features(
        db, images, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader, device=pycolmap.Device.cpu,
    )  # fmt: skip
    pycolmap.match_sequential(
        db, pairing_options=pycolmap.SequentialPairingOptions(overlap=10),
        device=pycolmap.Device.cpu,
    )  # fmt: skip
    t_match = time.perf_counter()
    rec = pycolmap.Reconstruction()
    database = pycolmap.Database.open(db)
    for camera in database.read_all_cameras():
        rec.add_camera_with_trivial_rig(camera)
    rows = {int(s): i for i, s in enumerate(track.stamps_ns)}
    for image in database.read_all_images():
        i = rows[int(image.name.removesuffix(".jpg"))]
        r_wc = Rotation.from_quat(track.quat_xyzw[i])
        r_cw = r_wc.inv()
        t_cw = -r_cw.apply(track.positions[i])
        pose = pycolmap.Rigid3d(np.hstack((r_cw.as_matrix(), t_cw[:, None])))
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=image.name, camera_id=image.camera_id, image_id=image.image_id),
            pose,
        )
    database.close()
    out_dir = work / "sparse"
    out_dir.mkdir(exist_ok=True)
    rec = pycolmap.triangulate_points(rec, db, images, out_dir)
    wall = time.perf_counter() - t0
    first_ns, first_uv, xyz, length = [], [], [], []
    for p in rec.points3D.values():
        obs = min(p.track.elements, key=lambda e: rec.images[e.image_id].name)
        image = rec.images[obs.image_id]
        first_ns.append(int(image.name.removesuffix(".jpg")))
        first_uv.append((np.asarray(image.points2D[obs.point2D_idx].xy) - 0.5).tolist())
        xyz.append(np.asarray(p.xyz).tolist())
        length.append(int(p.track.length()))
    result = {
        "first_stamp_ns": first_ns,
        "first_uv": first_uv,
        "xyz": xyz,
        "track_length": length,
        "extract_match_s": t_match - t0,
    }
    return result, wall


def colmap_figures(result: dict, truth: SceneTruth, wall_s: float) -> MapFigures:
    """COLMAP's figures: points with a track of at least 6 images."""
    length = np.asarray(result["track_length"], dtype=np.int64)
    keep = length >= MIN_SIGHTINGS
    stamps = np.asarray(result["first_stamp_ns"], dtype=np.int64)[keep]
    uv = np.asarray(result["first_uv"], dtype=np.float64).reshape(-1, 2)[keep]
    xyz = np.asarray(result["xyz"], dtype=np.float64).reshape(-1, 3)[keep]
    err = np.linalg.norm(xyz - truth.true_points(stamps, uv), axis=1)
    med, p90 = _quantiles(err / truth.true_depths(stamps, uv))
    return MapFigures("COLMAP (extract, match_sequential, triangulate_points)", int(keep.sum()),
                      med, p90, wall_s)  # fmt: skip


def cached_colmap(log: Path, ref_out: Path, cache: Path) -> tuple[dict, float, bool]:
    """COLMAP's result for ``log``, from the cache when there (keyed by bytes + version)."""
    import importlib.metadata

    try:
        version = importlib.metadata.version("pycolmap")
    except importlib.metadata.PackageNotFoundError:
        version = "absent"
    key = cache / f"{log.stem}-{_digest(log)}-pycolmap{version}.json"
    if key.exists():
        doc = json.loads(key.read_text())
        return doc["result"], doc["wall_s"], True
    work = cache / f"{log.stem}-{_digest(log)}"
    work.mkdir(parents=True, exist_ok=True)
    result, wall = run_colmap(log, ref_out, work)
    key.write_text(json.dumps({"result": result, "wall_s": wall, "load": _load()}))
    return result, wall, False


# ----------------------------------------------------------------------------- main
def second_log(cache: Path, seed: int, model: str, seconds: float) -> Path:
    """Simulate (once) the second log: another seed and camera model."""
    log = cache / f"corridor-seed{seed}-{model}-{seconds:g}s.mcap"
    if not log.exists():
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        subprocess.run(
            [sys.executable, "-m", "ratkf_cli", "simulate", str(log), "--seed", str(seed),
             "--camera-model", model, "--seconds", str(seconds), "--jpeg-quality", "85",
             "--force"],
            check=True, env=env,
        )  # fmt: skip
    return log


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("logs", nargs="*", type=Path, help="logs with a .truth.json beside them")
    p.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "ratkf-colmap")
    p.add_argument("--seed", type=int, default=7, help="seed of the second simulated log")
    p.add_argument("--camera-model", default="rational_polynomial", help="its camera model")
    p.add_argument("--seconds", type=float, default=10.0, help="its duration, s")
    p.add_argument(
        "--ratkf", action="append", help="'label|ratkf run arguments' (repeat)", default=None
    )
    p.add_argument("--repeats", type=int, default=1, help="ratkf runs per configuration")
    p.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="another checkout (e.g. git worktree of main): every configuration also runs "
        "with its ratkf_cli, just before this one's (before/after in one run)",
    )
    p.add_argument("--json", action="store_true", help="also print the figures as JSON")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the side-by-side on every log and print the tables."""
    a = parse_args(argv)
    a.cache.mkdir(parents=True, exist_ok=True)
    logs = a.logs or [
        ROOT / "sample_logs" / "corridor.mcap",
        second_log(a.cache, a.seed, a.camera_model, a.seconds),
    ]
    configs = [c.split("|", 1) for c in (a.ratkf or DEFAULT_RATKF)]
    doc = []
    for log in logs:
        truth = SceneTruth.load(Path(f"{log}.truth.json"))
        figures: list[MapFigures] = []
        loads = []
        for label, extra in configs:
            roots = [("base " + label, a.baseline)] if a.baseline else []
            for name, root in [*roots, (label, ROOT)]:
                out = a.cache / f"{log.stem}-{name.replace(' ', '_').replace('+', '_')}.mcap"
                loads.append(_load())
                wall = run_ratkf(log, out, extra.split(), a.repeats, root)
                if wall is not None:
                    figures += ratkf_figures(out, truth, name, wall)
        ref_out = a.cache / f"{log.stem}-{configs[0][0].replace(' ', '_').replace('+', '_')}.mcap"
        result, colmap_wall, cached = cached_colmap(log, ref_out, a.cache)
        ref = colmap_figures(result, truth, colmap_wall)
        print(f"\n## {log.name} ({len(truth.image_stamps_ns)} images)\n")
        print(f"ratkf timed at: {loads[0]} (first) .. {loads[-1]} (last configuration)")
        print(f"COLMAP: {'cached' if cached else 'run now'}, {colmap_wall:.1f} s "
              f"({result['extract_match_s']:.1f} s extraction + matching)\n")  # fmt: skip
        print("| map | landmarks seen >= 6 | median err/depth | p90 | wall | "
              "landmarks / COLMAP | median / COLMAP | wall / COLMAP |")  # fmt: skip
        print("|---|---|---|---|---|---|---|---|")
        print(ref.row(None))
        for f in figures:
            print(f.row(ref))
        doc.append(
            {"log": str(log), "colmap": ref.__dict__, "ratkf": [f.__dict__ for f in figures]}
        )
    if a.json:
        print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
