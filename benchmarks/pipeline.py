"""``ratkf run`` against the bare loop (read + decode + KLT), frames per second and ratio.

Usage::

    python benchmarks/pipeline.py [LOG] [--repeats 3] [--init-depth 10]

``LOG`` defaults to the bundled ``sample_logs/corridor.mcap`` (100 images, 640x480 JPEG).
The bare loop is what anybody writing their own loop cannot avoid: the same reader
(``open_log``) reading every message, decoding each image the same way
(``adapters.gray_from_image``) and the same KLT tracker (``FeatureTracker``, same
settings); no pose synchronisation, no filter, no writing. Against it, ``ratkf run``
(:func:`ratkf_cli.pipeline.run`, every output topic on, input topics copied, zstd chunks)
with 1, 2 and 4 methods taken from ``METHODS`` (rational first). Each configuration is run
``--repeats`` times, interleaved, and the best wall time is kept; the ratios come from
the same run. A second table splits the writer's cost per topic for the largest run.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ratkf_cli.config import RunConfig  # noqa: E402
from ratkf_cli.estimation import METHODS, FilterParams  # noqa: E402
from ratkf_cli.logio import adapters  # noqa: E402
from ratkf_cli.logio.reader import open_log  # noqa: E402
from ratkf_cli.logio.topics import select_topics  # noqa: E402
from ratkf_cli.pipeline import run  # noqa: E402
from ratkf_cli.tracking.klt import FeatureTracker, TrackerParams  # noqa: E402

#: preferred order of the methods added one by one
ORDER = ("rational", "ekf", "idp-rational", "ukf", "idp", "pf")


def bare_loop(path: Path) -> tuple[int, float]:
    """``(images, seconds)`` of read + decode + track over the whole log."""
    t0 = time.perf_counter()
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
    return images, time.perf_counter() - t0


def ratkf_run(
    path: Path, out: Path, methods: tuple[str, ...], init_depth: float
) -> tuple[int, float]:
    """``(images, seconds)`` of a whole ``ratkf run`` (every output, input copied)."""
    config = RunConfig(
        input_path=path,
        output_path=out,
        methods=methods,
        filter=FilterParams(init_depth_m=init_depth, init_depth_sigma_m=init_depth / 2),
        force=True,
    )
    t0 = time.perf_counter()
    summary = run(config)
    return summary.images_processed, time.perf_counter() - t0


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
    args = parser.parse_args()
    print(
        f"# {platform.machine()}, {os.cpu_count()} CPUs, numpy {np.__version__}, "
        f"python {platform.python_version()}, {time.strftime('%Y-%m-%d')}, log {args.log}"
    )
    sets = method_sets()
    best: dict[str, tuple[int, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.mcap"
        ratkf_run(args.log, out, ("rational",), args.init_depth)  # warm caches and imports
        for _ in range(args.repeats):
            for name, fn in [("bare", lambda: bare_loop(args.log))] + [
                ("+".join(s), lambda s=s: ratkf_run(args.log, out, s, args.init_depth))
                for s in sets
            ]:
                images, seconds = fn()
                if name not in best or seconds < best[name][1]:
                    best[name] = (images, seconds)
        size_mb = out.stat().st_size / 1e6
    bare_images, bare_s = best["bare"]
    print(f"{'run':<40}{'images':>7}{'s':>8}{'fps':>8}{'x bare':>8}")
    previous = None
    for name, (images, seconds) in best.items():
        ratio = seconds / bare_s
        extra = "" if previous is None or name == "bare" else f"  (+{seconds / previous - 1:.1%})"
        print(f"{name:<40}{images:>7}{seconds:>8.2f}{images / seconds:>8.1f}{ratio:>8.2f}{extra}")
        if name != "bare":
            previous = seconds
    print(f"# output of the last run: {size_mb:.1f} MB")


if __name__ == "__main__":
    main()
