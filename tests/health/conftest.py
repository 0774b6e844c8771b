"""Logs and runs shared by the health and report tests (each run made once per session)."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main

sys.path.insert(0, str(Path(__file__).parent))
import variants  # noqa: E402
from variants import RunResult, rewrite  # noqa: E402


@pytest.fixture(scope="session")
def health_logs(tmp_path_factory: pytest.TempPathFactory, sample_log: Path) -> dict[str, Path]:
    """The corridor; as PoseStamped, /tf and time-shifted rosbag2s; 5 s corridors as a
    ROS 1 bag and with the rational_polynomial and equidistant lens models."""
    d = tmp_path_factory.mktemp("health_logs")
    out = {
        "corridor": sample_log,
        "pose_stamped": rewrite(sample_log, d / "pose_stamped", pose="pose_stamped"),
        "tf": rewrite(sample_log, d / "tf", pose="tf"),
        "shifted": rewrite(sample_log, d / "shifted", camera_shift_s=0.3),
    }
    for name, args in {
        "bag": ["--format", "bag"],
        "rational_polynomial": ["--camera-model", "rational_polynomial"],
        "equidistant": ["--camera-model", "equidistant"],
    }.items():
        path = d / (f"{name}.bag" if name == "bag" else f"{name}.mcap")
        result = CliRunner().invoke(main, ["simulate", str(path), "--seconds", "5", *args])
        assert result.exit_code == 0, result.output
        out[name] = path
    return out


@pytest.fixture(scope="session")
def health_run(
    health_logs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> Callable[[str], RunResult]:
    """``get(case)``: ``(exit code, --json summary, stderr, output MCAP)`` of one case of
    :data:`variants.CASES` (``ratkf run --json --no-copy-input``), run once."""
    root = tmp_path_factory.mktemp("health_runs")
    done: dict[str, RunResult] = {}

    def get(case: str) -> RunResult:
        if case not in done:
            log, args = variants.CASES[case]
            out = root / f"{case}.mcap"
            result = CliRunner().invoke(
                main,
                ["run", str(health_logs[log]), "-o", str(out), "--no-copy-input", "--json", *args],
            )
            assert result.exit_code in (0, 3), result.output
            done[case] = (result.exit_code, json.loads(result.stdout), result.stderr, out)
        return done[case]

    return get
