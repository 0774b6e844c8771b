"""``ratkf layout`` and ``ratkf run --layout`` (issue 17): a Foxglove layout JSON built from
the output's channels, every panel pointing at data the output holds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main
from ratkf_cli.layout import OutputChannels, build_layout
from ratkf_cli.logio import open_log
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate


@pytest.fixture(scope="module")
def output(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A two-method output and the layout ``run --layout`` wrote beside it."""
    d = tmp_path_factory.mktemp("layout")
    log = d / "corridor.mcap"
    simulate(SimulateConfig(out=log, scenario=CorridorScenario(seconds=1.5, fps=10.0)))
    out, layout = d / "out.mcap", d / "from_run.json"
    args = ["run", str(log), "-o", str(out), "--method", "ekf", "--method", "rational"]
    result = CliRunner().invoke(main, [*args, "--layout", str(layout)])
    assert result.exit_code == 0, result.output
    assert f"Foxglove layout: {layout}" in result.output
    return out, layout


def _referenced_topics(layout: dict[str, Any]) -> set[str]:
    """Every topic a panel of ``layout`` reads."""
    topics: set[str] = set()
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!")[0]
        if kind == "3D":
            topics |= set(config["topics"])
        elif kind == "ImageViewPanel":
            topics |= {config["cameraTopic"], *config["enabledMarkerTopics"]}
        elif kind == "Plot":
            topics |= {p["value"].split(".")[0] for p in config["paths"]}
        elif kind == "RawMessages":
            topics.add(config["topicPath"])
        elif kind == "DiagnosticSummary":
            topics.add(config["topicToRender"])
    return topics


def _panels(tree: Any) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    return _panels(tree["first"]) + _panels(tree["second"])


def test_run_layout_refers_only_to_topics_of_the_output(output: tuple[Path, Path]) -> None:
    out, layout_path = output
    layout = json.loads(layout_path.read_text(encoding="utf-8"))
    assert set(layout) == {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    assert sorted(_panels(layout["layout"])) == sorted(layout["configById"])
    kinds = sorted(p.split("!")[0] for p in layout["configById"])
    assert kinds == [
        "3D",
        "DiagnosticSummary",
        "ImageViewPanel",
        "Plot",
        "Plot",
        "Plot",
        "RawMessages",
    ]
    with open_log(out) as log:
        present = {t.topic: t.count for t in log.topics()}
    referenced = _referenced_topics(layout)
    assert referenced <= set(present), referenced - set(present)
    assert all(present[t] > 0 for t in referenced)
    three_d = layout["configById"]["3D!ratkf-3d"]
    assert three_d["followTf"] == "camera_optical_frame"
    assert three_d["followMode"] == "follow-position"
    for leaf in ("cloud", "ellipsoids"):  # the first method shown, the other listed
        assert three_d["topics"][f"/ratkf/ekf/{leaf}"]["visible"] is True
        assert three_d["topics"][f"/ratkf/rational/{leaf}"]["visible"] is False
    assert three_d["topics"]["/ratkf/ekf/cloud"]["colorField"] == "rgba"
    # each cloud message holds the landmarks retired at its image: the panel accumulates
    assert three_d["topics"]["/ratkf/ekf/cloud"]["decayTime"] >= 1e6
    assert "/camera/camera_info" in three_d["topics"]  # the camera frustum
    image = layout["configById"]["ImageViewPanel!ratkf-image"]
    assert image["cameraTopic"] == "/camera/image_raw/compressed"
    assert image["enabledMarkerTopics"] == ["/ratkf/tracks"]
    plots = [c for p, c in layout["configById"].items() if p.startswith("Plot!")]
    assert [[p["value"] for p in c["paths"]] for c in plots] == [
        [f"/ratkf/{m}/diagnostics.{field}" for m in ("ekf", "rational")]
        for field in ("mean_nis", "corrected", "rejected")
    ]


def test_layout_command_matches_run_layout(output: tuple[Path, Path], tmp_path: Path) -> None:
    out, from_run = output
    target = tmp_path / "l.json"
    result = CliRunner().invoke(main, ["layout", str(out), "-o", str(target), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["methods"] == ["ekf", "rational"]
    assert (summary["world_frame"], summary["camera_frame"]) == ("odom", "camera_optical_frame")
    assert target.read_text(encoding="utf-8") == from_run.read_text(encoding="utf-8")
    again = CliRunner().invoke(main, ["layout", str(out), "-o", str(target)])
    assert again.exit_code == 1 and "layout file exists (pass --force" in again.output
    forced = CliRunner().invoke(main, ["layout", str(out), "-o", str(target), "--force"])
    assert forced.exit_code == 0, forced.output
    default = CliRunner().invoke(main, ["layout", str(out)])
    assert default.exit_code == 0 and out.with_suffix(".layout.json").exists()


def test_layout_of_a_log_that_is_not_a_ratkf_output(tmp_path: Path) -> None:
    log = tmp_path / "in.mcap"
    simulate(SimulateConfig(out=log, scenario=CorridorScenario(seconds=0.3, fps=10.0)))
    result = CliRunner().invoke(main, ["layout", str(log), "-o", str(tmp_path / "l.json")])
    assert result.exit_code == 1
    assert result.output.startswith(f"Error: {log}: not a ratkf output")
    assert not (tmp_path / "l.json").exists()
    missing = CliRunner().invoke(main, ["layout", str(tmp_path / "nope.mcap")])
    assert missing.exit_code == 1 and missing.output.startswith("Error:")


def test_a_new_per_method_topic_needs_no_layout_change() -> None:
    """A PointCloud2 or MarkerArray leaf the table does not know still gets drawn."""
    ch = OutputChannels(
        path=Path("out.mcap"),
        methods=("rational",),
        method_topics={
            "rational": {
                "diagnostics": ("/ratkf/rational/diagnostics", "ratkf_msgs/msg/FrameDiagnostics"),
                "cloud": ("/ratkf/rational/cloud", "sensor_msgs/msg/PointCloud2"),
                "retired_cloud": ("/ratkf/rational/retired_cloud", "sensor_msgs/msg/PointCloud2"),
                "retired": ("/ratkf/rational/retired", "ratkf_msgs/msg/LandmarkArray"),
            }
        },
        image_topic=None,
        camera_info_topic=None,
        world_frame="map",
        camera_frame="cam",
        topics={"/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"},
    )
    layout = build_layout(ch)
    topics = layout["configById"]["3D!ratkf-3d"]["topics"]
    assert set(topics) == {"/ratkf/rational/cloud", "/ratkf/rational/retired_cloud"}
    assert "ImageViewPanel!ratkf-image" not in layout["configById"]  # no camera topic copied
    assert sorted(_panels(layout["layout"])) == sorted(layout["configById"])
