"""The numbers behind ``ratkf paper``'s figures, the Monte-Carlo study and the command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main
from ratkf_cli.paper import MonteCarloConfig, example_2d, innovation_sweep
from ratkf_cli.paper.montecarlo import run_monte_carlo


def test_2d_example_numbers_of_fig_2_to_5() -> None:
    ex = example_2d()
    np.testing.assert_allclose(ex.prior_x, [10.0, 2.5])
    assert ex.observation == pytest.approx(-0.5)
    # Fig. 4: the plain update goes behind the observers
    np.testing.assert_allclose(ex.ekf_x, [-5.0, -1.25], atol=1e-3)
    # Fig. 5: r and the corrected point on the line of sight, at the real point
    assert ex.r == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_allclose(ex.rational_x, ex.true_point, atol=1e-6)
    assert np.trace(ex.rational_P) > np.trace(ex.ekf_P)


def test_innovation_sweep_numbers_of_fig_6() -> None:
    sw = innovation_sweep()
    assert sw.innovations_px.tolist() == list(range(1, 101))
    # without correction the distance grows with the innovation, past the observer
    assert np.all(np.diff(sw.ekf_distance) > 0)
    assert sw.ekf_distance[-1] > 10.0 and sw.ekf_points[-1, 2] < 0.0
    # with correction every update stays within 5 mm of its triangulated point
    assert sw.rational_distance.max() < 5e-3
    assert np.all(np.diff(sw.r) < 0) and 0.3 < sw.r[-1] < 0.4
    # the true points are on the first line of sight, nearer for larger innovations
    ray = sw.prior_x / sw.prior_x[2]
    np.testing.assert_allclose(sw.true_points, sw.true_points[:, 2:3] * ray, atol=1e-12)
    assert np.all(np.diff(sw.true_points[:, 2]) < 0)


def test_small_monte_carlo_shows_the_effect() -> None:
    cfg = MonteCarloConfig(
        landmarks=300,
        timing_landmarks=500,
        pf_particles=100,
        methods=("ekf", "rational", "idp-rational"),
    )
    res = run_monte_carlo(cfg)
    ekf, rat = res.score("ekf", "far"), res.score("rational", "far")
    assert ekf.divergence_rate > 0.2 and rat.divergence_rate <= 0.1 * ekf.divergence_rate
    assert rat.integrity >= 0.95 and 2.1 <= rat.anees <= 4.5  # ANEES = mean NEES
    for setting in ("far", "near"):
        idp = res.score("idp-rational", setting)
        assert idp.integrity >= 0.95 and 2.1 <= idp.anees <= 4.5, setting
    assert res.score("rational", "near").integrity < 0.5  # the XYZ weakness, shown


def test_batch_is_the_optimum_of_the_monte_carlo_study() -> None:
    """The offline reference: consistent, and the same whatever the initial depth."""
    cfg = MonteCarloConfig(landmarks=300, timing_landmarks=500, methods=("rational", "batch"))
    res = run_monte_carlo(cfg)
    far, near = res.score("batch", "far"), res.score("batch", "near")
    for sc in (far, near):
        assert sc.integrity >= 0.95 and 2.1 <= sc.anees <= 4.5 and sc.divergence_rate == 0
    assert far.median_rel_error == pytest.approx(near.median_rel_error, rel=0.05)
    assert far.median_rel_error <= res.score("rational", "far").median_rel_error * 1.05
    assert far.us_per_update > 0


def test_ratkf_paper_quick_writes_figures_and_table(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    result = CliRunner().invoke(main, ["paper", str(out), "--quick"])
    assert result.exit_code == 0, result.output
    names = {p.name for p in out.iterdir()}
    assert {
        "fig2_2d_example.png",
        "fig4_2d_example.png",
        "fig5_2d_example.png",
        "fig6_innovation_sweep.png",
        "monte_carlo.png",
        "results.md",
        "results.json",
    } <= names
    for name in names:
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "results.md").read_text(encoding="utf-8")
    for method in ("ekf", "rational", "ukf", "idp", "idp-rational", "pf", "batch"):
        assert f"| far | {method} |" in md and f"| near | {method} |" in md
    assert "### Every method against the optimum" in md
    assert "| far | batch | " in md.split("### Every method against the optimum")[1]
    data = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert data["example_2d"]["r"] == pytest.approx(0.4, abs=1e-6)
    assert len(data["monte_carlo"]["scores"]) == 14
    assert "near" in result.output and "idp-rational" in result.output


def test_ratkf_paper_help() -> None:
    result = CliRunner().invoke(main, ["paper", "--help"])
    assert result.exit_code == 0 and "--quick" in result.output
