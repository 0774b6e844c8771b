"""``ratkf report``: PNGs and a self-contained index.html from any run output (issue 16)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import cv2
import pytest
from click.testing import CliRunner
from variants import RunResult

from ratkf_cli.cli import main
from ratkf_cli.evaluation.plots import require_matplotlib
from ratkf_cli.report.data import read_report_data
from ratkf_cli.report.figures import FIGURE_FILES, build_figures

Get = Callable[[str], RunResult]


def _report(out: Path, directory: Path, *args: str) -> dict[str, object]:
    result = CliRunner().invoke(main, ["report", str(out), str(directory), "--json", *args])
    assert result.exit_code == 0, result.output
    doc: dict[str, object] = json.loads(result.stdout)
    return doc


#: the report reads only the output MCAP: a run with a warning (pose_stamped), one with
#: findings (identity_mount), one whose copied input was a ROS 1 bag; the lens models and
#: pose sources of the other CORRECT cases change nothing it reads (their health is
#: checked in test_health_runs)
REPORT_CASES = ("corridor", "pose_stamped", "bag", "identity_mount")


@pytest.mark.parametrize("case", REPORT_CASES)
def test_report_of_each_test_log(health_run: Get, tmp_path: Path, case: str) -> None:
    _, run_doc, _, out = health_run(case)
    doc = _report(out, tmp_path / "report")
    index = tmp_path / "report" / "index.html"
    assert doc["index"] == str(index)
    pngs = sorted((tmp_path / "report").glob("*.png"))
    assert [p.name for p in pngs] == sorted(FIGURE_FILES)
    for png in pngs:
        image = cv2.imread(str(png))
        assert image is not None and image.shape[0] > 300 and image.shape[1] > 500
        assert image.std() > 10  # not blank
    page = index.read_text(encoding="utf-8")
    # self-contained: every image embedded, nothing loaded from elsewhere
    assert len(re.findall(r'<img src="data:image/png;base64,', page)) == len(FIGURE_FILES)
    assert "http://" not in page and "https://" not in page and "<script" not in page
    # the run's verdicts and findings, as the run printed them
    health = doc["health"]
    assert isinstance(health, dict)
    for m in run_doc["methods"]:
        assert health[m["method"]] == m["health"]
        assert f">{m['health']['verdict']}</td>" in page
        for f in m["health"]["findings"]:
            assert f["code"] in page


@pytest.mark.parametrize("case", ["corridor", "ekf_init_depth_20x"])
def test_every_figure_has_labelled_axes_and_data(health_run: Get, case: str) -> None:
    _, _, _, out = health_run(case)
    plt = require_matplotlib()
    figures = build_figures(plt, read_report_data(out))
    try:
        assert [name for name, _ in figures] == list(FIGURE_FILES)
        for name, fig in figures:
            axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
            assert axes, name
            for ax in axes:
                assert ax.get_xlabel() and ax.get_ylabel() and ax.get_title(), name
                drawn = len(ax.lines) + len(ax.collections) + len(ax.patches)
                assert drawn >= 1, name
                assert not [t for t in ax.texts if t.get_text().startswith("no ")], name
    finally:
        for _, fig in figures:
            plt.close(fig)


def test_report_with_truth_adds_eval(health_run: Get, sample_log: Path, tmp_path: Path) -> None:
    _, _, _, out = health_run("corridor")
    truth = sample_log.with_name(sample_log.name + ".truth.json")
    doc = _report(out, tmp_path / "r", "--truth", str(truth))
    figures = doc["figures"]
    assert isinstance(figures, list)
    assert any("/eval/" in str(p) for p in figures)
    page = (tmp_path / "r" / "index.html").read_text(encoding="utf-8")
    assert "Against the truth" in page
    assert page.count('<img src="data:image/png;base64,') == len(figures)


def test_report_errors_are_one_line(tmp_path: Path, sample_log: Path) -> None:
    runner = CliRunner()
    missing = runner.invoke(main, ["report", str(tmp_path / "nope.mcap"), str(tmp_path / "r")])
    assert missing.exit_code == 1
    assert missing.output.startswith("Error: ") and "not found" in missing.output
    not_output = runner.invoke(main, ["report", str(sample_log), str(tmp_path / "r")])
    assert not_output.exit_code == 1
    assert "not a ratkf output" in not_output.output
    assert not (tmp_path / "r" / "index.html").exists()


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

#: appended to a copy of the page: counts the images the browser decoded
_IMAGE_CHECK = """<script>
window.addEventListener("load", () => {
  const imgs = Array.from(document.images);
  const ok = imgs.filter(i => i.complete && i.naturalWidth > 0).length;
  document.body.setAttribute("data-images", ok + "/" + imgs.length);
});
</script>"""


def _chromium(*args: str) -> subprocess.CompletedProcess[str]:
    assert CHROMIUM is not None
    return subprocess.run(
        [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", *args],
        capture_output=True,
        text=True,
        timeout=180,
    )


def _open_in_chromium(page: Path) -> tuple[str, list[str]]:
    """``(data-images attribute, console lines)`` of ``page`` opened from disk."""
    check = page.with_name("browser_check.html")
    check.write_text(page.read_text(encoding="utf-8") + _IMAGE_CHECK, encoding="utf-8")
    done = _chromium(
        "--enable-logging=stderr",
        "--v=0",
        "--virtual-time-budget=10000",
        "--dump-dom",
        check.as_uri(),
    )
    check.unlink()
    found = re.search(r'data-images="([^"]*)"', done.stdout)
    console = [line for line in done.stderr.splitlines() if ":CONSOLE" in line]
    return (found.group(1) if found else ""), console


@pytest.mark.viewer
@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is not installed (apt chromium)")
@pytest.mark.skipif(
    os.environ.get("RATKF_VIEWER_TESTS") != "1",
    reason="slow (two browser starts, ~20 s): set RATKF_VIEWER_TESTS=1 to open the report",
)
def test_report_opens_in_headless_chromium(health_run: Get, tmp_path: Path) -> None:
    # the check itself can fail: a page with a console error and a missing image
    bad = tmp_path / "bad" / "index.html"
    bad.parent.mkdir()
    bad.write_text('<html><body><script>nope();</script><img src="gone.png"></body></html>')
    images, console = _open_in_chromium(bad)
    assert images == "0/1" and console
    _, _, _, out = health_run("identity_mount")
    _report(out, tmp_path / "report")
    index = tmp_path / "report" / "index.html"
    images, console = _open_in_chromium(index)
    assert images == f"{len(FIGURE_FILES)}/{len(FIGURE_FILES)}"
    assert console == []
    shot = tmp_path / "report" / "screenshot.png"
    _chromium(
        "--hide-scrollbars", "--window-size=1200,2400", f"--screenshot={shot}", index.as_uri()
    )
    image = cv2.imread(str(shot))
    assert image is not None and image.shape[:2] == (2400, 1200)
