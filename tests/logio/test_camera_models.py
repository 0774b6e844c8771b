"""``ratkf simulate --camera-model`` renders each lens; ``run`` estimates depths within 5 %."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ratkf_cli.config import RunConfig
from ratkf_cli.pipeline import run
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate
from ratkf_cli.simulate.truth import SceneTruth, default_truth_path


def final_map(path: Path, method: str = "rational") -> dict[str, np.ndarray]:
    """Final ``/ratkf/<method>/map`` of an output: positions, covariances, first sightings."""
    last = None
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, _c, _m, msg in reader.iter_decoded_messages(topics=[f"/ratkf/{method}/map"]):
            last = msg
    assert last is not None
    lms = last.landmarks
    return {
        "pos": np.array([[lm.position.x, lm.position.y, lm.position.z] for lm in lms]),
        "cov": np.array([lm.covariance for lm in lms]),
        "sightings": np.array([lm.sightings for lm in lms]),
        "first_ns": np.array(
            [lm.first_stamp.sec * 10**9 + lm.first_stamp.nanosec for lm in lms], dtype=np.int64
        ),
        "first_uv": np.array([[lm.first_u, lm.first_v] for lm in lms], dtype=np.float64),
    }


@pytest.mark.parametrize("lens", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_each_camera_model_renders_and_estimates_depth(lens: str, tmp_path: Path) -> None:
    log = tmp_path / "corridor.mcap"
    scenario = CorridorScenario(seconds=4.0, fps=10.0, lens=lens)
    simulate(SimulateConfig(out=log, scenario=scenario))
    out = tmp_path / "out.mcap"
    run(RunConfig(input_path=log, output_path=out, copy_input=False))
    truth = SceneTruth.load(default_truth_path(log))
    assert truth.camera.distortion_model == lens
    m = final_map(out)
    seen = m["sightings"] >= 6
    assert seen.sum() > 100
    true_pts = truth.true_points(m["first_ns"][seen], m["first_uv"][seen])
    true_depth = truth.true_depths(m["first_ns"][seen], m["first_uv"][seen])
    rel = np.linalg.norm(m["pos"][seen] - true_pts, axis=1) / true_depth
    median = float(np.median(rel))
    print(f"{lens}: {int(seen.sum())} landmarks, median relative depth error {median:.4f}")
    assert median <= 0.05
