"""The real TUM sequence (issue 22, Done-when 2): 16 real frames at 1 Hz with motion-capture
poses, scored against a multi-view triangulation of the same tracks with those poses.

The reference is :mod:`ratkf_cli.evaluation.triangulation` (the ``batch`` method's solver
over every sighting, exact poses). The figures are printed by
``benchmarks/tum_sequence.py``; the thresholds are the issue's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ratkf_cli.config import RunConfig
from ratkf_cli.estimation import STATUS_DIVERGED
from ratkf_cli.evaluation.output_log import read_run_output
from ratkf_cli.evaluation.triangulation import (
    ReferenceScore,
    SightingLog,
    score_against,
    triangulate,
)
from ratkf_cli.pipeline import run
from ratkf_cli.tracking import TrackerParams


def _scores(folder: Path, out: Path, tracker: str) -> dict[str, ReferenceScore]:
    sightings = SightingLog()
    config = RunConfig(
        input_path=folder,
        output_path=out,
        methods=("rational", "ekf"),
        tracker=TrackerParams(kind=tracker),
        copy_input=False,
    )
    summary = run(config, on_tracks=sightings)
    assert summary.images_processed == 16
    output = read_run_output(out)
    assert output.camera_model is None  # --no-copy-input: K from the folder's calibration
    K = np.array([[535.4, 0, 320.1], [0, 539.2, 247.6], [0, 0, 1]])
    reference = triangulate(sightings, K)
    # the tracks agree with the mocap poses: the epipolar gate admits matches within the
    # default pose noise of a covariance-free source (0.2 deg, about 1.9 px here)
    assert np.median(reference.rms_px) < 4.0
    scores = {}
    for name, m in output.methods.items():
        fm = m.final_map
        diverged = fm.status == STATUS_DIVERGED
        scores[name] = score_against(fm.ids, fm.positions_xyz, fm.sightings, diverged, reference)
    # the map's sightings are the tracker's: a landmark seen 4+ times is a track of 4+
    assert scores["rational"].seen_enough == int((sightings.lengths() >= 4).sum())
    return scores


def test_descriptor_tracks_on_the_real_sequence(tum_folder: Path, tmp_path: Path) -> None:
    orb = _scores(tum_folder, tmp_path / "orb.mcap", "auto")  # 1 Hz: auto is orb
    klt = _scores(tum_folder, tmp_path / "klt.mcap", "klt")
    rational = orb["rational"]
    assert rational.seen_enough >= 300
    assert rational.diverged == 0
    assert rational.scored >= 0.95 * rational.seen_enough
    assert rational.median_rel < 0.05
    # for comparison: KLT keeps fewer landmarks long enough, ekf diverges where rational not
    assert klt["rational"].seen_enough < rational.seen_enough
    assert orb["ekf"].diverged > 0
