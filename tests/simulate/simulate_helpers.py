"""Helpers of the simulator tests (a module name unique across the test tree)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ratkf_cli.simulate import CorridorScenario, SceneTruth, SimulateConfig, simulate
from ratkf_cli.simulate.run import SimulationSummary


@dataclass(frozen=True)
class SimLog:
    """A simulated log with its config, summary and loaded truth."""

    path: Path
    config: SimulateConfig
    summary: SimulationSummary
    truth: SceneTruth


def make_log(root: Path, name: str, **kwargs: object) -> SimLog:
    scenario_kw = {k: kwargs.pop(k) for k in list(kwargs) if k in ("seconds", "fps", "seed")}
    config = SimulateConfig(out=root / name, scenario=CorridorScenario(**scenario_kw), **kwargs)
    summary = simulate(config)
    return SimLog(config.out, config, summary, SceneTruth.load(summary.truth_path))
