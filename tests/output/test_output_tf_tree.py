"""One tf tree in the output (issue 17): the copied /tf and /tf_static with ratkf's /tf
give every frame one parent and reach the camera optical frame from the world frame at
every image, for each pose source layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from rewritten_logs import rewrite_log
from tf_logs import assert_one_tf_tree

from ratkf_cli.cli import main
from ratkf_cli.logio import adapters, open_log
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate
from ratkf_cli.sync.tf_tree import StaticTfTree

CAMERA = "camera_optical_frame"


@pytest.fixture(scope="module")
def corridor(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("tf_tree") / "corridor.mcap"
    simulate(SimulateConfig(out=log, scenario=CorridorScenario(seconds=1.5, fps=10.0)))
    return log


def _run(log: Path, out: Path, *args: str) -> dict[str, object]:
    import json

    result = CliRunner().invoke(main, ["run", str(log), "-o", str(out), "--json", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.output[result.output.index("{") :])


def _mount(log: Path) -> str:
    """The sample's camera mount (base_link <- camera optical frame) as --extrinsics."""
    tree = StaticTfTree()
    with open_log(log) as reader:
        for raw in reader.messages(["/tf_static"]):
            for link in adapters.transforms_from_tf(reader.decode(raw)):
                tree.add(link)
    tf = tree.lookup("base_link", CAMERA)
    return " ".join(f"{v:.17g}" for v in [*tf.translation, *tf.quat_xyzw])


def test_odometry_with_a_tf_static_chain_publishes_the_pose_child(
    corridor: Path, tmp_path: Path
) -> None:
    out = tmp_path / "odom.mcap"
    _run(corridor, out)
    tree = assert_one_tf_tree(out, CAMERA)
    assert tree.parents["base_link"] == {"odom"}  # ratkf's /tf: odom -> base_link
    assert tree.parents[CAMERA] == {"camera_link"}  # the copied /tf_static's parent


def test_pose_on_tf_publishes_nothing_more(corridor: Path, tmp_path: Path) -> None:
    log = rewrite_log(
        corridor, tmp_path / "tf_bag", odom=False, tf=True, pose_stamped=False, tf_static=True
    )
    out = tmp_path / "tf.mcap"
    _run(log, out, "--pose-tf", "odom:base_link")
    tree = assert_one_tf_tree(out, CAMERA)
    # the input's /tf holds odom -> base_link already: every /tf sample is the input's
    assert set(tree.samples) - tree.static == {("odom", "base_link")}
    assert len(tree.samples[("odom", "base_link")]) == 75  # 1.5 s of 50 Hz odometry


def test_input_tf_already_holding_world_to_base_link(corridor: Path, tmp_path: Path) -> None:
    log = rewrite_log(
        corridor, tmp_path / "both_bag", odom=True, tf=True, pose_stamped=False, tf_static=True
    )
    out = tmp_path / "both.mcap"
    _run(log, out, "--pose-topic", "/odom")
    tree = assert_one_tf_tree(out, CAMERA)
    assert len(tree.samples[("odom", "base_link")]) == 75  # only the input's


def test_pose_stamped_without_child_frame_uses_the_static_tree_root(
    corridor: Path, tmp_path: Path
) -> None:
    log = rewrite_log(
        corridor, tmp_path / "ps_bag", odom=False, tf=False, pose_stamped=True, tf_static=True
    )
    out = tmp_path / "ps.mcap"
    summary = _run(log, out)
    tree = assert_one_tf_tree(out, CAMERA)
    assert tree.parents["base_link"] == {"odom"}
    assert any("no child frame" in w for w in summary["warnings"])  # type: ignore[union-attr]


def test_pose_stamped_without_any_tf_places_the_camera_itself(
    corridor: Path, tmp_path: Path
) -> None:
    log = rewrite_log(
        corridor, tmp_path / "bare_bag", odom=False, tf=False, pose_stamped=True, tf_static=False
    )
    out = tmp_path / "bare.mcap"
    _run(log, out)
    tree = assert_one_tf_tree(out, CAMERA)
    assert set(tree.samples) == {("odom", CAMERA)}


def test_extrinsics_without_tf_static_publish_pose_and_mount(
    corridor: Path, tmp_path: Path
) -> None:
    log = rewrite_log(
        corridor, tmp_path / "ext_bag", odom=True, tf=False, pose_stamped=False, tf_static=False
    )
    out = tmp_path / "ext.mcap"
    _run(log, out, "--extrinsics", _mount(corridor))
    tree = assert_one_tf_tree(out, CAMERA)
    assert tree.parents["base_link"] == {"odom"} and tree.parents[CAMERA] == {"base_link"}
    assert not tree.static


def test_extrinsics_overriding_a_tf_static_chain_keep_its_parents(
    corridor: Path, tmp_path: Path
) -> None:
    out = tmp_path / "override.mcap"
    _run(corridor, out, "--extrinsics", "0.1 0 0.3 -0.5 0.5 -0.5 0.5")
    # the camera sits where the filters put it; camera_link keeps its static parent
    tree = assert_one_tf_tree(out, CAMERA)
    assert tree.parents["camera_link"] == {"base_link"}
    assert tree.parents["base_link"] == {"odom"}


def test_no_copy_input_publishes_world_to_camera(corridor: Path, tmp_path: Path) -> None:
    out = tmp_path / "nocopy.mcap"
    _run(corridor, out, "--no-copy-input")
    tree = assert_one_tf_tree(out, CAMERA)
    assert set(tree.samples) == {("odom", CAMERA)}
    assert np.isfinite([s[1] for s in tree.samples[("odom", CAMERA)]]).all()
