"""A real sequence scored: each tracker and method against a ground-truth-pose triangulation.

Usage::

    python benchmarks/tum_sequence.py [TUM_FOLDER] [--tracker klt --tracker orb ...]
        [--max-features 300]

``TUM_FOLDER`` defaults to ``../shared/external_datasets/tum_fr3_long_office_household_1hz``
(16 usable real 640x480 frames at 1 Hz with motion-capture poses). For each tracker,
``ratkf run`` (library call) with ``rational`` and ``ekf`` side by side; every sighting is
collected (``on_tracks``) and each track seen in 2+ images with 1+ degree of parallax is
triangulated with the ground-truth poses (:mod:`ratkf_cli.evaluation.triangulation`). Printed
per tracker: track lengths (images per track), landmarks seen in 4+ images, and per method
the diverged landmarks and the median / 90th percentile distance to the triangulation as
a fraction of the depth, over landmarks seen 4+ times.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ratkf_cli.config import RunConfig  # noqa: E402
from ratkf_cli.estimation import STATUS_DIVERGED  # noqa: E402
from ratkf_cli.evaluation.output_log import read_run_output  # noqa: E402
from ratkf_cli.evaluation.triangulation import SightingLog, score_against, triangulate  # noqa: E402
from ratkf_cli.tracking import TrackerParams  # noqa: E402

#: ``../shared/external_datasets/`` beside the repository (or beside a worktree's parent)
DEFAULT = next(
    (
        base / "shared/external_datasets/tum_fr3_long_office_household_1hz"
        for base in (ROOT.parent, ROOT.parent.parent)
        if (base / "shared/external_datasets").is_dir()
    ),
    ROOT.parent / "shared/external_datasets/tum_fr3_long_office_household_1hz",
)


def measure(folder: Path, tracker: str, max_features: int, out: Path) -> list[str]:
    """The report lines of one tracker on ``folder``."""
    sightings = SightingLog()
    config = RunConfig(
        input_path=folder,
        output_path=out,
        methods=("rational", "ekf"),
        tracker=TrackerParams(kind=tracker, max_features=max_features),
        copy_input=False,
        force=True,
    )
    from ratkf_cli.pipeline import run

    t0 = time.perf_counter()
    summary = run(config, on_tracks=sightings)
    elapsed = time.perf_counter() - t0
    output = read_run_output(out)
    K = _camera_matrix(output, folder)
    reference = triangulate(sightings, K)
    lengths = sightings.lengths()
    lines = [
        f"{tracker} ({summary.tracker_reason or summary.tracker}): {summary.images_processed} "
        f"images, {elapsed:.1f} s; tracks {lengths.size}, images per track median "
        f"{np.median(lengths):.0f} mean {lengths.mean():.2f} p90 {np.percentile(lengths, 90):.0f} "
        f"max {lengths.max()}; seen in 4+ images {(lengths >= 4).sum()}; triangulated "
        f"{reference.ids.size} (median RMS {np.median(reference.rms_px):.2f} px)"
    ]
    for name, m in output.methods.items():
        fm = m.final_map
        s = score_against(
            fm.ids, fm.positions_xyz, fm.sightings, fm.status == STATUS_DIVERGED, reference
        )
        lines.append(
            f"  {name:9s} landmarks {s.landmarks}, seen 4+ {s.seen_enough}, scored {s.scored}, "
            f"diverged {s.diverged}, distance to triangulation / depth: median "
            f"{100 * s.median_rel:.2f} % p90 {100 * s.p90_rel:.2f} %"
        )
    return lines


def _camera_matrix(output: object, folder: Path) -> np.ndarray:
    from ratkf_cli.evaluation.truth import camera_model_from_log

    return camera_model_from_log(folder).K


def main() -> int:
    """Print the figures of each tracker."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", nargs="?", type=Path, default=DEFAULT)
    ap.add_argument("--tracker", action="append", choices=("klt", "orb", "sift", "auto"))
    ap.add_argument("--max-features", type=int, default=300)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for tracker in args.tracker or ["klt", "orb", "sift"]:
            out = Path(tmp) / f"{tracker}.mcap"
            print("\n".join(measure(args.folder, tracker, args.max_features, out)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
