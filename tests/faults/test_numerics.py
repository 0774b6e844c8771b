"""Degenerate geometry never writes a NaN or an infinity: such landmarks are flagged."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ratkf_cli.cli import main
from ratkf_cli.simulate.run import SimulateConfig, simulate
from ratkf_cli.simulate.scenario import CorridorScenario

from .logtools import rewrite_log


def _all_finite(value: Any) -> bool:
    """Every float reachable in a decoded message is finite."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, (list, tuple)):
        return all(_all_finite(v) for v in value)
    if isinstance(value, (bytes, bytearray, str, int)) or value is None:
        return True
    if isinstance(value, np.ndarray):
        return bool(np.isfinite(value).all()) if value.dtype.kind == "f" else True
    slots = getattr(value, "__slots__", ())
    return all(_all_finite(getattr(value, s)) for s in slots)


def _check_output(out: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    with out.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            if channel.topic.startswith("/ratkf/") or channel.topic in ("/tf", "/diagnostics"):
                assert _all_finite(decoded), channel.topic
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def _run(log: Path, out: Path) -> None:
    args = [
        "run",
        str(log),
        "-o",
        str(out),
        "-q",
        "--no-copy-input",
        "--max-features",
        "80",
        "--method",
        "ekf",
        "--method",
        "rational",
        "--init-depth",
        "10",
    ]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output


@pytest.fixture(scope="module")
def standing_still(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("still") / "still.mcap"
    scenario = CorridorScenario(
        seconds=2.0, speed_mps=0.0, weave_amplitude_m=0.0, yaw_weave_deg=0.0
    )
    simulate(SimulateConfig(out=out, scenario=scenario))
    return out


@pytest.fixture(scope="module")
def rotating(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rot") / "rot.mcap"
    scenario = CorridorScenario(
        seconds=2.0,
        speed_mps=0.0,
        weave_amplitude_m=0.0,
        yaw_weave_deg=15.0,
        yaw_weave_period_s=2.0,
    )
    simulate(SimulateConfig(out=out, scenario=scenario))
    return out


def test_zero_baseline_writes_only_finite_values(standing_still: Path, tmp_path: Path) -> None:
    out = tmp_path / "o.mcap"
    _run(standing_still, out)
    assert _check_output(out)["/ratkf/rational/map"] >= 1


def test_rotation_in_place_writes_only_finite_values(rotating: Path, tmp_path: Path) -> None:
    out = tmp_path / "o.mcap"
    _run(rotating, out)
    assert _check_output(out)["/ratkf/ekf/map"] >= 1


def test_huge_pose_jumps_write_only_finite_values(tmp_path: Path, sample_log: Path) -> None:
    """Odometry teleporting by kilometres makes huge innovations and near-zero depths."""

    def jump(topic: str, i: int, msg: Any) -> Any:
        if topic == "/odom" and i % 37 == 0:
            msg.pose.pose.position.x += 1e3 * (1 if i % 2 else -1)
        return msg

    log = tmp_path / "jumpy.mcap"
    rewrite_log(sample_log, log, jump)
    out = tmp_path / "o.mcap"
    _run(log, out)
    assert _check_output(out)["/ratkf/rational/cloud"] >= 1
