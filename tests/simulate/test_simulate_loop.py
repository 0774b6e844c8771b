"""The ``loop`` scenario: a closed path of any length, exact truth, ``--resolution``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main
from ratkf_cli.errors import ConfigError
from ratkf_cli.simulate import LoopScenario, SceneTruth
from ratkf_cli.simulate.truth import default_truth_path

_NS = 1_000_000_000


def test_hours_long_path_stays_in_the_corridor_and_closes() -> None:
    sc = LoopScenario(seconds=4 * 3600.0, fps=10.0)
    lap_s = sc.lap_length_m / sc.speed_mps
    t = np.linspace(0.0, sc.seconds, 200_001)
    stamps = sc.start_ns + np.round(t * _NS).astype(np.int64)
    pos = sc.base_poses(stamps).translation
    # inside the ring: outside the block by at least 1 m, inside the outer walls by 1 m
    ax, ay, w = sc.inner_half_x_m, sc.inner_half_y_m, sc.corridor_width_m
    outside_block = np.maximum(np.abs(pos[:, 0]) - ax, np.abs(pos[:, 1]) - ay)
    assert outside_block.min() >= 1.0
    assert (np.abs(pos[:, 0]) <= ax + w - 1.0).all() and (np.abs(pos[:, 1]) <= ay + w - 1.0).all()
    # continuous (no jump between samples of 72 ms at 0.5 m/s) and closed: a lap later
    # the robot is where it was
    assert np.linalg.norm(np.diff(pos, axis=0), axis=1).max() < 0.05
    lap = sc.base_poses(
        np.array([sc.start_ns + 10 * _NS, sc.start_ns + 10 * _NS])
        + np.array([0, int(round(lap_s * _NS))])
    )
    np.testing.assert_allclose(lap.translation[0], lap.translation[1], atol=1e-6)


@pytest.mark.parametrize("at_s", [1.0, 16.0, 19.0, 33.0, 1234.5, 7000.25])
def test_twist_is_the_derivative_of_the_pose(at_s: float) -> None:
    """On straights and on arcs, laps later too: central differences of the true pose."""
    sc = LoopScenario(seconds=7200.0)
    stamp = sc.start_ns + int(at_s * _NS)
    h = 1000  # ns
    poses = sc.base_poses(np.array([stamp - h, stamp + h], dtype=np.int64))
    rot = sc.base_poses(np.array([stamp], dtype=np.int64)).rotation
    vel_w = (poses.translation[1] - poses.translation[0]) / (2 * h / _NS)
    dyaw = (poses.rotation[1] * poses.rotation[0].inv()).as_rotvec()[2] / (2 * h / _NS)
    linear, angular = sc.base_twists(np.array([stamp], dtype=np.int64))
    np.testing.assert_allclose(linear[0], rot.inv().apply(vel_w)[0], atol=1e-5)
    assert angular[0, 2] == pytest.approx(dyaw, abs=1e-5)
    assert np.linalg.norm(linear[0]) == pytest.approx(sc.speed_mps, rel=1e-9)


def test_every_camera_ray_hits_the_scene() -> None:
    sc = LoopScenario(seconds=300.0, fps=1.0)
    geometry = sc.geometry()
    stamps = sc.image_stamps_ns()
    poses = sc.camera_poses(stamps)
    rng = np.random.default_rng(0)
    for i in range(0, stamps.size, 7):
        dirs = poses.rotation[i].apply(rng.normal(size=(200, 3)))
        _points, depth, index = geometry.intersect(np.tile(poses.translation[i], (200, 1)), dirs)
        assert (index >= 0).all() and np.isfinite(depth).all()


def test_loop_validation() -> None:
    with pytest.raises(ConfigError, match="no lateral weave"):
        LoopScenario(weave_amplitude_m=0.1)
    with pytest.raises(ConfigError, match="corridor_width_m must be > 0"):
        LoopScenario(corridor_width_m=0.0)


def test_cli_long_loop_with_resolution_and_depth(tmp_path: Path) -> None:
    """A loop longer than the corridor allows, small images, depth: every format still
    works end to end (simulate, then run and eval against the truth)."""
    out = tmp_path / "loop.mcap"
    args = ["simulate", str(out), "--scenario", "loop", "--seconds", "20", "--fps", "2"]
    result = CliRunner().invoke(main, [*args, "--resolution", "160x120", "--depth"])
    assert result.exit_code == 0, result.output
    truth = SceneTruth.load(default_truth_path(out))
    assert (truth.camera.width, truth.camera.height) == (160, 120)
    assert truth.camera.K[0, 0] == pytest.approx(480.0 * 160 / 640)
    assert len(truth.image_stamps_ns) == 40
    run = CliRunner().invoke(main, ["run", str(out), "-o", str(tmp_path / "o.mcap"), "--quiet"])
    assert run.exit_code == 0, run.output
    ev = CliRunner().invoke(
        main, ["eval", str(tmp_path / "o.mcap"), "--truth", str(out) + ".truth.json"]
    )
    assert ev.exit_code == 0, ev.output
    db3 = tmp_path / "loop_db3"
    result = CliRunner().invoke(
        main,
        ["simulate", str(db3), "--scenario", "loop", "--seconds", "15", "--fps", "1"]
        + ["--format", "db3", "--resolution", "64x48"],
    )
    assert result.exit_code == 0, result.output
    assert db3.is_dir()


@pytest.mark.parametrize("value", ["320", "320x", "axb", "8x8", "320x240x3"])
def test_bad_resolution_is_a_usage_error(tmp_path: Path, value: str) -> None:
    result = CliRunner().invoke(main, ["simulate", str(tmp_path / "x.mcap"), "--resolution", value])
    assert result.exit_code == 2
    assert "--resolution" in result.output


def test_corridor_too_long_points_to_the_loop(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["simulate", str(tmp_path / "x.mcap"), "--seconds", "60"])
    assert result.exit_code == 1
    assert "--scenario loop" in result.output
