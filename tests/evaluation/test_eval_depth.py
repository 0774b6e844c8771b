"""Depth truth: ``ratkf simulate --depth`` logs score like the scene truth (Done-when 2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from rosbags.highlevel import AnyReader

from ratkf_cli.cli import main
from ratkf_cli.evaluation import EvalConfig, evaluate
from ratkf_cli.evaluation.truth.common import DEPTH_EDGE
from ratkf_cli.evaluation.truth.depth import _depth_metres, _sample
from ratkf_cli.simulate import CorridorScenario, SceneTruth, SimulateConfig, simulate
from ratkf_cli.simulate.messages import TYPESTORE, depth_image


@pytest.fixture(scope="module")
def depth_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("depth")
    log = d / "rgbd.mcap"
    simulate(SimulateConfig(out=log, scenario=CorridorScenario(seconds=4.0), depth=True))
    out = d / "out.mcap"
    args = ["run", str(log), "-o", str(out)]
    args += ["--init-depth", "10", "--method", "ekf", "--method", "rational", "--quiet"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    return log, out


def test_simulated_depth_topic_is_registered_optical_depth(depth_run: tuple[Path, Path]) -> None:
    log, _ = depth_run
    truth = SceneTruth.load(log.with_name(log.name + ".truth.json"))
    assert truth.document["log"]["depth_image"] == "/camera/depth/image_raw"
    with AnyReader([log]) as reader:
        conns = [c for c in reader.connections if c.topic == "/camera/depth/image_raw"]
        assert len(conns) == 1 and conns[0].msgtype == "sensor_msgs/msg/Image"
        conn, _t, raw = next(reader.messages(connections=conns))
        msg = reader.deserialize(raw, conn.msgtype)
    assert (msg.encoding, msg.width, msg.height, msg.step) == ("16UC1", 640, 480, 1280)
    assert msg.header.frame_id == truth.camera.frame_id
    stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
    assert stamp == int(truth.image_stamps_ns[0])
    depth = _depth_metres(msg, "test")
    uv = np.array([[100.0, 50.0], [320.0, 240.0], [600.0, 400.0], [17.0, 460.0]])
    want = truth.true_depths(np.full(4, stamp, dtype=np.int64), uv)
    assert np.allclose(_sample(depth, uv, "nearest"), want, atol=6e-4)  # mm rounding


def test_32fc1_and_invalid_depth_round_trip() -> None:
    z = np.full((4, 5), 2.5, dtype=np.float32)
    z[1, 2] = np.nan
    z[0, 0] = 70.0  # beyond 16UC1's 65.535 m: no return
    for enc in ("32FC1", "16UC1"):
        msg = depth_image(1, "cam", z, enc)
        back = TYPESTORE.deserialize_cdr(
            TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/Image"), "sensor_msgs/msg/Image"
        )
        m = _depth_metres(back, enc)
        assert np.isnan(_sample(m, np.array([[2.0, 1.0]]), "nearest"))[0]
        assert _sample(m, np.array([[3.0, 2.0], [9.0, 9.0]]), "nearest")[0] == pytest.approx(2.5)
        assert np.isnan(_sample(m, np.array([[9.0, 9.0]]), "nearest"))[0]  # off the image
        assert np.isnan(_sample(m, np.array([[1.5, 0.5]]), "bilinear"))[0]  # next to a hole
        assert _sample(m, np.array([[3.5, 2.5]]), "bilinear")[0] == pytest.approx(2.5)
    assert np.isnan(
        _sample(
            _depth_metres(depth_image(1, "c", z, "16UC1"), "t"), np.array([[0.0, 0.0]]), "nearest"
        )
    )[0]


def test_depth_truth_and_scene_truth_agree_within_one_percent(
    depth_run: tuple[Path, Path],
) -> None:
    log, out = depth_run
    sidecar = log.with_name(log.name + ".truth.json")
    depth = evaluate(EvalConfig(out, log))
    scene = evaluate(EvalConfig(out, sidecar))
    scene_run_pose = evaluate(EvalConfig(out, sidecar, truth_pose="run"))
    assert depth.truth.kind == "depth" and depth.truth.camera_pose == "run"
    # the same landmarks are scored
    assert np.array_equal(depth.truth.ids, scene.truth.ids)
    assert np.array_equal(depth.truth.valid, scene.truth.valid)
    # the depth-edge test reads the depth image's 7×7 block as the scene's ray casts
    edge = scene.truth.reason == DEPTH_EDGE
    assert edge.sum() > 5 and np.array_equal(depth.truth.reason == DEPTH_EDGE, edge)
    ok = scene.truth.valid
    assert ok.sum() > 300
    z = scene.truth.depth_m[ok]
    # depth: millimetre rounding only; position: plus the run's pose error at the first image
    dz = np.abs(depth.truth.depth_m[ok] - z) / z
    assert dz.max() < 0.001
    dp = np.linalg.norm(depth.truth.points_w[ok] - scene.truth.points_w[ok], axis=1) / z
    assert np.median(dp) < 0.005 and np.mean(dp < 0.01) > 0.98
    dq = np.linalg.norm(depth.truth.points_w[ok] - scene_run_pose.truth.points_w[ok], axis=1) / z
    assert dq.max() < 0.001
    for a, b, c in zip(depth.metrics, scene.metrics, scene_run_pose.metrics, strict=True):
        assert a.scored == b.scored == c.scored
        for key in ("median_error_m", "p90_error_m", "median_rel_error", "p90_rel_error"):
            va, vb, vc = getattr(a, key), getattr(b, key), getattr(c, key)
            assert va == pytest.approx(vc, rel=0.01), (a.method, key)  # same pose: within 1 %
            assert va == pytest.approx(vb, rel=0.05), (a.method, key)
        for key in ("gross_error_rate", "integrity"):
            assert getattr(a, key) == pytest.approx(getattr(c, key), abs=0.01), (a.method, key)


def test_depth_topic_discovery_errors(depth_run: tuple[Path, Path], tmp_path: Path) -> None:
    log, out = depth_run
    runner = CliRunner()
    r = runner.invoke(main, ["eval", str(out), "--truth", str(log), "--truth-depth-topic", "/x"])
    assert r.exit_code == 1
    assert r.output.strip() == (
        f"Error: {log}: --truth-depth-topic '/x' is not a sensor_msgs/msg/Image topic of the "
        "log (Image topics: /camera/depth/image_raw)"
    )
    r = runner.invoke(main, ["eval", str(out), "--truth", str(log), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    assert doc["truth"]["kind"] == "depth"
    assert "/camera/depth/image_raw (16UC1, registered, nearest" in doc["truth"]["detail"]
