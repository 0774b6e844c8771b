"""The health verdict on real runs: correct setups are ok, broken ones are caught (issue 16).

Every case is a ``ratkf run`` through the CLI on a log written by the real writers (see
``conftest.py``); the broken setups are the mistakes users make: a wrong camera mount, a
pose noise far too small, camera and pose clocks 0.3 s apart, an initial depth 20 times
the scene's.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from variants import CORRECT, IDENTITY_MOUNT, RunResult

from ratkf_cli.cli import main

Get = Callable[[str], RunResult]


def _health(doc: dict[str, Any], method: str = "rational") -> dict[str, Any]:
    (m,) = [m for m in doc["methods"] if m["method"] == method]
    health: dict[str, Any] = m["health"]
    return health


def _rejected_share(doc: dict[str, Any], method: str = "rational") -> float:
    (m,) = [m for m in doc["methods"] if m["method"] == method]
    return float(m["rejected"] / (m["updates"] + m["rejected"]))


def test_pose_stamped_gets_the_default_noise_with_a_warning_before_the_table(
    health_logs: dict[str, Path], health_run: Get, tmp_path: Path
) -> None:
    log = health_logs["pose_stamped"]
    result = CliRunner().invoke(main, ["run", str(log), "-o", str(tmp_path / "o.mcap")])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    warning = next(i for i, line in enumerate(lines) if "has no covariance" in line)
    table = next(i for i, line in enumerate(lines) if line.startswith("method"))
    assert warning < table
    assert "/pose (geometry_msgs/msg/PoseStamped)" in lines[warning]
    assert "0.01 m and 0.2 deg" in lines[warning] and "--pose-sigma" in lines[warning]
    row = lines[table + 2].split()
    assert row[0] == "rational" and row[-1] == "ok"
    _, doc, _, _ = health_run("pose_stamped")
    assert any("has no covariance" in w for w in doc["warnings"])
    assert _rejected_share(doc) < 0.05
    assert _health(doc) == {"verdict": "ok", "findings": []}


@pytest.mark.parametrize("case", CORRECT)
def test_correct_setups_are_ok_and_fail_on_warn_exits_0(health_run: Get, case: str) -> None:
    code, doc, _, _ = health_run(case)
    assert _health(doc) == {"verdict": "ok", "findings": []}, _health(doc)
    assert code == 0
    assert _rejected_share(doc) < 0.05


def test_the_verdict_is_on_the_last_diagnostics(health_run: Get) -> None:
    _, doc, _, out = health_run("corridor")
    assert not any("no covariance" in w for w in doc["warnings"])  # /odom has its own
    statuses = _last_diagnostics(out)
    assert statuses["ratkf/rational"]["health"] == "ok"
    assert statuses["ratkf/rational"]["_level"] == "0"
    assert json.loads(statuses["ratkf/rational"]["health_json"]) == _health(doc)


def _last_diagnostics(path: Path) -> dict[str, dict[str, str]]:
    last = None
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, _c, _m, msg in reader.iter_decoded_messages(topics=["/diagnostics"]):
            last = msg
    assert last is not None
    out = {s.name: {kv.key: kv.value for kv in s.values} for s in last.status}
    for s in last.status:
        out[s.name]["_level"] = str(s.level)
        out[s.name]["_message"] = s.message
    return out


@pytest.mark.parametrize("case", ["identity_mount", "turned_mount"])
def test_a_wrong_mount_is_bad_names_extrinsics_and_fails_on_warn(
    health_run: Get, case: str
) -> None:
    code, doc, err, out = health_run(case)
    health = _health(doc)
    assert health["verdict"] == "bad"
    assert code == 3 and "Error: health reached --fail-on warn" in err
    rejected = next(f for f in health["findings"] if f["code"] == "rejected_updates")
    assert rejected["level"] == "bad" and "--extrinsics" in rejected["message"]
    assert rejected["value"] > rejected["threshold"]
    statuses = _last_diagnostics(out)
    assert statuses["ratkf/rational"]["_level"] == "2"  # ERROR
    assert "health bad" in statuses["ratkf/rational"]["_message"]
    assert "--extrinsics" in statuses["ratkf/rational"]["health/rejected_updates"]


def test_pose_noise_100_times_too_small_is_caught(health_run: Get) -> None:
    # the corridor's odometry noise is 5 mm and 0.1 deg (and so is its covariance)
    _, doc, _, _ = health_run("pose_sigma_too_small")
    health = _health(doc)
    assert health["verdict"] in ("warn", "bad")
    assert any("--pose-sigma" in f["message"] for f in health["findings"])


def test_camera_and_pose_stamps_0_3_s_apart_are_caught(health_run: Get) -> None:
    _, doc, _, _ = health_run("shifted_0.3s")
    health = _health(doc)
    assert health["verdict"] in ("warn", "bad")
    assert any("time offset" in f["message"] for f in health["findings"])


def test_ekf_with_an_initial_depth_20_times_the_scene_diverges_and_is_caught(
    health_run: Get,
) -> None:
    _, doc, _, _ = health_run("ekf_init_depth_20x")
    health = _health(doc, "ekf")
    assert health["verdict"] in ("warn", "bad")
    diverged = next(f for f in health["findings"] if f["code"] == "diverged_landmarks")
    assert "--init-depth" in diverged["message"]


def test_batch_reports_health_and_fail_on(short_sample_log: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    args = ["batch", str(short_sample_log), "--workers", "1", "--no-copy-input"]
    good = runner.invoke(main, [*args, "-o", str(tmp_path / "good"), "--fail-on", "warn"])
    assert good.exit_code == 0, good.output
    assert "rational health" in good.output.splitlines()[0]
    summary = json.loads((tmp_path / "good" / "summary.json").read_text())
    assert summary["jobs"][0]["health"]["rational"]["verdict"] == "ok"
    bad = runner.invoke(
        main,
        [*args, "-o", str(tmp_path / "bad"), "--extrinsics", IDENTITY_MOUNT, "--fail-on", "warn"],
    )
    assert bad.exit_code == 3, bad.output
    assert "bad" in bad.output and "rejected_updates" in bad.output
    summary = json.loads((tmp_path / "bad" / "summary.json").read_text())
    assert summary["jobs"][0]["health"]["rational"]["verdict"] == "bad"
