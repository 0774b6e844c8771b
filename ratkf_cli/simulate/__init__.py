"""Synthetic robot logs with exact ground truth: a textured scene, a ray-casting renderer,
scenarios, and writers for MCAP and rosbag2.

Entry point: :func:`simulate` with a :class:`SimulateConfig`; scoring: :class:`SceneTruth`.
The library never prints; errors derive from :class:`ratkf_cli.errors.RatkfError`.
"""

from __future__ import annotations

from ratkf_cli.simulate.errors import TruthError
from ratkf_cli.simulate.loop import LoopScenario
from ratkf_cli.simulate.render import Renderer, RenderSettings
from ratkf_cli.simulate.run import SimulateConfig, SimulationSummary, Topics, simulate
from ratkf_cli.simulate.scenario import SCENARIOS, CorridorScenario, OdometryTrack, Scenario
from ratkf_cli.simulate.scene import Rectangle, SceneGeometry, TexturedScene
from ratkf_cli.simulate.truth import SceneTruth, default_truth_path
from ratkf_cli.simulate.writer import FORMATS

__all__ = [
    "FORMATS",
    "SCENARIOS",
    "CorridorScenario",
    "LoopScenario",
    "OdometryTrack",
    "Rectangle",
    "RenderSettings",
    "Renderer",
    "Scenario",
    "SceneGeometry",
    "SceneTruth",
    "SimulateConfig",
    "SimulationSummary",
    "TexturedScene",
    "Topics",
    "TruthError",
    "default_truth_path",
    "simulate",
]
