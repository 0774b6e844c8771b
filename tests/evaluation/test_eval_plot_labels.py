"""eval's plots say what they count and show what they draw (issue 23, item 9)."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner
from matplotlib.colors import to_rgb

from ratkf_cli.cli import main
from ratkf_cli.estimation.records import STATUS_DIVERGED, STATUS_LOST


@pytest.fixture(scope="module")
def figures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    from ratkf_cli.evaluation import EvalConfig, evaluate
    from ratkf_cli.evaluation.output_log import read_run_output
    from ratkf_cli.evaluation.plots import build_figures

    tmp = tmp_path_factory.mktemp("labels")
    log, out = tmp / "log.mcap", tmp / "out.mcap"
    for args in (
        ["simulate", str(log), "--seconds", "3"],
        ["run", str(log), "-o", str(out), "--method", "ekf", "--quiet", "--init-depth", "10"],
    ):
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 0, result.output
    config = EvalConfig(out, Path(f"{log}.truth.json"))
    report = evaluate(config)
    return dict(build_figures(read_run_output(out), report.truth, report.scores, config))


def test_map_title_says_which_landmarks_it_counts(figures: dict[str, object]) -> None:
    fig = figures["map_topdown.png"]
    (ax,) = [a for a in fig.axes if a.get_title()]  # type: ignore[attr-defined]
    title = ax.get_title()
    assert "landmarks shown (≥ 6 sightings)" in title
    assert "of them diverged" in title and "of all" in title


def test_lost_landmarks_are_not_the_grey_of_the_true_points(figures: dict[str, object]) -> None:
    from ratkf_cli.evaluation.plots import _STATUS_COLOURS

    for status in (STATUS_LOST, STATUS_DIVERGED):
        r, g, b = to_rgb(_STATUS_COLOURS[status][1])
        assert max(r, g, b) - min(r, g, b) > 0.3, status  # a colour, not a grey
    fig = figures["map_topdown.png"]
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]  # type: ignore[attr-defined]
    assert "true points (grey)" in labels


def test_nees_target_line_is_inside_the_axes(figures: dict[str, object]) -> None:
    fig = figures["nees_over_time.png"]
    ax2 = fig.axes[1]  # type: ignore[attr-defined]
    (target,) = [ln for ln in ax2.get_lines() if "target" in str(ln.get_label())]
    level = float(target.get_ydata()[0])
    bottom, top = ax2.get_ylim()
    assert level == pytest.approx(99.7)
    assert top - level >= 0.03 * (top - bottom)  # not hidden in the frame
