"""The output in a real Foxglove Studio (issue 17): optional, slow (minutes per view).

Opens outputs with their ``ratkf layout`` in the headless Foxglove 1.48 of
``../shared/viewer`` (see its README) at the middle and the end of the log: the page
loads, the Problems tab says "No problems found", no "Missing transform" warning (one tf
tree), and no panel is left waiting for data. For the bundled sample (two methods) and a
rosbag2 log whose pose is on ``/tf`` (``--pose-tf``).

Runs only with ``RATKF_VIEWER_TESTS=1`` and the viewer installed (``RATKF_VIEWER_DIR``: its
folder, when it is not ``../shared/viewer``); the screenshots are kept
in pytest's temporary directory (their paths are printed) for a look by eye.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from rewritten_logs import rewrite_log

from ratkf_cli.cli import main

ROOT = Path(__file__).resolve().parents[2]
#: ``../shared/viewer`` beside the checkout (or beside its parent, for a worktree), or
#: ``$RATKF_VIEWER_DIR``.
_CANDIDATES = [ROOT.parent / "shared" / "viewer", ROOT.parents[1] / "shared" / "viewer"]
VIEW = (
    Path(os.environ["RATKF_VIEWER_DIR"])
    if "RATKF_VIEWER_DIR" in os.environ
    else next((d for d in _CANDIDATES if d.is_dir()), _CANDIDATES[0])
) / "view.py"
VIEWER_HOME = Path(os.environ.get("VIEWER_HOME", Path.home() / ".cache" / "foxglove-viewer"))
SAMPLE = ROOT / "sample_logs" / "corridor.mcap"

pytestmark = [
    pytest.mark.viewer,
    pytest.mark.skipif(
        not VIEW.exists() or not (VIEWER_HOME / "web" / "assets" / "index.js").exists(),
        reason=f"the Foxglove viewer is not installed ({VIEW.parent}/setup.sh)",
    ),
    pytest.mark.skipif(
        os.environ.get("RATKF_VIEWER_TESTS") != "1",
        reason="slow (minutes per view): set RATKF_VIEWER_TESTS=1 to open outputs in Foxglove",
    ),
]

#: What a panel shows while it has no data (Image, DiagnosticSummary, RawMessages, 3D).
NO_DATA = ("Waiting for", "No data", "Frame not found")


def _view(out: Path, layout: Path, at_s: float, shot: Path) -> dict[str, object]:
    args = [sys.executable, str(VIEW), str(out), "--layout", str(layout), "--at", str(at_s)]
    for _attempt in range(2):  # the page load has a fixed timeout; a busy machine misses it
        done = subprocess.run(
            [*args, "--shot", str(shot), "--wait", "90"], capture_output=True, text=True
        )
        if done.returncode == 0:
            break
    assert done.returncode == 0, done.stderr[-2000:]
    report: dict[str, object] = json.loads(done.stdout)
    print(f"screenshot {shot}: {at_s} s")
    return report


def _check(out: Path, layout: Path, tmp_path: Path, name: str) -> None:
    for at_s in (5.0, 9.9):  # the middle and the end of the 10 s log
        report = _view(out, layout, at_s, tmp_path / f"{name}_{at_s:g}.png")
        assert report["loaded"] is True
        assert report["no_problems"] is True, report["problems_tab"]
        assert report["missing_transforms"] == []
        text = str(report["problems_tab"])
        assert not [s for s in NO_DATA if s in text], text


def test_bundled_sample_in_foxglove(tmp_path: Path) -> None:
    out, layout = tmp_path / "sample.mcap", tmp_path / "sample.layout.json"
    args = ["run", str(SAMPLE), "-o", str(out), "--method", "ekf", "--method", "rational"]
    result = CliRunner().invoke(main, [*args, "--layout", str(layout), "-q"])
    assert result.exit_code == 0, result.output
    _check(out, layout, tmp_path, "sample")


def test_pose_tf_rosbag2_in_foxglove(tmp_path: Path) -> None:
    log = rewrite_log(
        SAMPLE, tmp_path / "tf_bag", odom=False, tf=True, pose_stamped=False, tf_static=True
    )
    out, layout = tmp_path / "tf.mcap", tmp_path / "tf.layout.json"
    args = ["run", str(log), "-o", str(out), "--pose-tf", "odom:base_link"]
    result = CliRunner().invoke(main, [*args, "--layout", str(layout), "-q"])
    assert result.exit_code == 0, result.output
    _check(out, layout, tmp_path, "tf")
