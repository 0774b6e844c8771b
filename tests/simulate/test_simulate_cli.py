"""``ratkf simulate`` through click: summary line, refusal to overwrite, usage errors."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main
from ratkf_cli.errors import ConfigError, LogWriteError
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate


def test_help_has_an_example() -> None:
    result = CliRunner().invoke(main, ["simulate", "--help"])
    assert result.exit_code == 0
    assert "Example" in result.output and "ratkf simulate corridor.mcap" in result.output
    for flag in (
        "--scenario",
        "--format",
        "--seconds",
        "--fps",
        "--seed",
        "--raw-images",
        "--force",
    ):
        assert flag in result.output


def test_writes_and_prints_one_summary_line(tmp_path: Path) -> None:
    out = tmp_path / "sim.mcap"
    result = CliRunner().invoke(main, ["simulate", str(out), "--seconds", "0.3", "--seed", "2"])
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"wrote {out} (mcap): 3 frames, 15 odometry, ")
    assert lines[0].endswith(f"truth {out}.truth.json")
    assert out.is_file() and (tmp_path / "sim.mcap.truth.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim.mcap", "sim.mcap.truth.json"]


def test_refuses_existing_output_without_force(tmp_path: Path) -> None:
    out = tmp_path / "sim.mcap"
    out.write_bytes(b"precious")
    runner = CliRunner()
    result = runner.invoke(main, ["simulate", str(out), "--seconds", "0.2"])
    assert result.exit_code == 1
    assert result.output.strip().splitlines()[-1] == (
        f"Error: {out}: already exists (use --force to overwrite)"
    )
    assert out.read_bytes() == b"precious"
    result = runner.invoke(main, ["simulate", str(out), "--seconds", "0.2", "--force"])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_force_replaces_a_bag_but_never_another_directory(tmp_path: Path) -> None:
    runner = CliRunner()
    bag = tmp_path / "bag"
    args = ["simulate", str(bag), "--format", "rosbag2-mcap", "--seconds", "0.2"]
    assert runner.invoke(main, args).exit_code == 0
    assert runner.invoke(main, [*args, "--force"]).exit_code == 0
    assert sorted(p.name for p in bag.iterdir()) == ["bag.mcap", "metadata.yaml"]
    other = tmp_path / "notabag"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    result = runner.invoke(main, ["simulate", str(other), "--seconds", "0.2", "--force"])
    assert result.exit_code == 1
    assert "is a directory but not a rosbag2 bag" in result.output
    assert (other / "keep.txt").read_text() == "x"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--fps", "40"], "odometry rate 50.0 Hz must be at least 1.5 x the camera rate"),
        (["--seconds", "30"], "more than the corridor allows"),
        (["--seconds", "0.01"], "gives no image"),
    ],
)
def test_bad_scenarios_are_one_error_line(tmp_path: Path, args: list[str], message: str) -> None:
    result = CliRunner().invoke(main, ["simulate", str(tmp_path / "x.mcap"), *args])
    assert result.exit_code == 1
    assert result.output.startswith("Error: ") and message in result.output
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "args",
    [["--format", "bag3"], ["--seconds", "-1"], ["--scenario", "moon"], ["--seed", "-3"]],
)
def test_usage_errors_exit_2(tmp_path: Path, args: list[str]) -> None:
    result = CliRunner().invoke(main, ["simulate", str(tmp_path / "x.mcap"), *args])
    assert result.exit_code == 2


def test_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(LogWriteError, match="does not exist"):
        simulate(
            SimulateConfig(out=tmp_path / "no" / "x.mcap", scenario=CorridorScenario(seconds=0.2))
        )


def test_failure_leaves_nothing_behind(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"

    def boom(done: int, total: int) -> None:
        if done == 2:
            raise RuntimeError("interrupted on purpose")

    with pytest.raises(RuntimeError, match="on purpose"):
        simulate(SimulateConfig(out=out, scenario=CorridorScenario(seconds=0.3)), progress=boom)
    assert not list(tmp_path.iterdir())


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="JPEG quality"):
        SimulateConfig(out=Path("x.mcap"), jpeg_quality=0)
    with pytest.raises(ConfigError, match="unknown format"):
        SimulateConfig(out=Path("x.mcap"), format="bag3")
    with pytest.raises(ConfigError, match="must end in .bag"):
        SimulateConfig(out=Path("x.mcap"), format="bag")
