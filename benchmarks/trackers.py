"""Per-image cost of each tracker on the same images and poses, and the ratio to KLT.

Usage::

    python benchmarks/trackers.py [LOG] [--repeats 5] [--tracker orb --tracker sift]

``LOG`` defaults to the bundled ``sample_logs/corridor.mcap`` (100 images, 640x480 JPEG,
10 Hz). One ``ratkf run`` collects the camera pose of every processed image
(``on_tracks``); the images are decoded once, then each tracker (``klt`` and the
descriptor trackers) tracks the whole sequence with those poses, ``--repeats`` times,
interleaved (klt, orb, sift, klt, orb, ...), and the best time per image is kept: ratios
from one run, as the machine's load changes between runs. Decoding is not counted (it is
the same for every tracker). Also printed: tracks per image and images per track.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ratkf_cli.config import RunConfig  # noqa: E402
from ratkf_cli.geometry.camera import CameraModel  # noqa: E402
from ratkf_cli.geometry.pose import CameraPose  # noqa: E402
from ratkf_cli.logio import adapters  # noqa: E402
from ratkf_cli.logio.reader import open_log  # noqa: E402
from ratkf_cli.logio.topics import select_topics  # noqa: E402
from ratkf_cli.pipeline import run  # noqa: E402
from ratkf_cli.tracking import TrackerParams, TrackFrame, make_tracker  # noqa: E402


def load(path: Path) -> tuple[CameraModel, list[tuple[np.ndarray, CameraPose]]]:
    """The camera and every processed image (grey) with the pose ``ratkf run`` gave it."""
    poses: dict[int, CameraPose] = {}

    def keep(pose: CameraPose, tracks: TrackFrame) -> None:
        poses[pose.stamp_ns] = pose

    with tempfile.TemporaryDirectory() as tmp:
        config = RunConfig(
            input_path=path,
            output_path=Path(tmp) / "out.mcap",
            copy_input=False,
            tracker=TrackerParams(kind="klt"),
        )
        run(config, on_tracks=keep)
    images = []
    camera = None
    with open_log(path) as log:
        topics = select_topics(log.topics(), str(path))
        wanted = [topics.image_topic] + (
            [topics.camera_info_topic] if topics.camera_info_topic else []
        )
        for raw in log.messages(wanted):
            msg = log.decode(raw)
            if raw.topic == topics.camera_info_topic:
                camera = camera or adapters.camera_model_from_info(msg)
                continue
            stamp = adapters.stamp_ns(msg)
            if stamp in poses:
                images.append((adapters.gray_from_image(msg), poses[stamp]))
    assert camera is not None, f"{path}: no CameraInfo"
    return camera, images


def track_all(camera: CameraModel, images: list, kind: str) -> tuple[float, list[TrackFrame]]:
    """Seconds for one tracker over every image, and its frames."""
    tracker = make_tracker(camera, dataclasses.replace(TrackerParams(), kind=kind))
    frames = []
    t0 = time.perf_counter()
    for gray, pose in images:
        frames.append(tracker.track(gray, pose))
    return time.perf_counter() - t0, frames


def main() -> int:
    """Print the per-image cost of each tracker and its ratio to KLT."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("log", nargs="?", type=Path, default=ROOT / "sample_logs/corridor.mcap")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tracker", action="append", choices=("orb", "sift"))
    args = ap.parse_args()
    kinds = ["klt", *(args.tracker or ["orb"])]
    camera, images = load(args.log)
    best = {k: float("inf") for k in kinds}
    frames: dict[str, list[TrackFrame]] = {}
    for _ in range(args.repeats):
        for kind in kinds:
            seconds, frames[kind] = track_all(camera, images, kind)
            best[kind] = min(best[kind], seconds)
    n = len(images)
    print(f"{args.log}: {n} images {camera.width}x{camera.height}, best of {args.repeats}")
    print(
        f"{'tracker':8s} {'ms/image':>9s} {'x klt':>6s} {'tracks/image':>13s} {'images/track':>13s}"
    )
    for kind in kinds:
        per_track = Counter(int(i) for f in frames[kind] for i in f.ids)
        lengths = np.array(list(per_track.values()))
        print(
            f"{kind:8s} {1e3 * best[kind] / n:9.2f} {best[kind] / best['klt']:6.2f} "
            f"{np.mean([len(f) for f in frames[kind]]):13.1f} {lengths.mean():13.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
