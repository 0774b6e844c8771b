"""``ratkf run --drift-consider/--residual-scaling``: covariances only, end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from click.testing import CliRunner

from ratkf_cli.cli import main
from ratkf_cli.evaluation import read_run_output


def test_tail_terms_widen_covariances_and_keep_estimates(tmp_path: Path) -> None:
    log = tmp_path / "sim.mcap"
    runner = CliRunner()
    # 10 images at 320x240: tracks long enough (>= 6 sightings), a few seconds of CPU
    sim_args = ["--seconds", "1.0", "--seed", "3", "--resolution", "320x240"]
    sim = runner.invoke(main, ["simulate", str(log), *sim_args])
    assert sim.exit_code == 0, sim.output
    maps = {}
    for name, flags in (("on", []), ("off", ["--no-drift-consider", "--no-residual-scaling"])):
        out = tmp_path / f"{name}.mcap"
        args = ["run", str(log), "-o", str(out), "--method", "rational", "--method", "batch"]
        args += ["--max-features", "120"]
        res = runner.invoke(main, [*args, "--quiet", "--no-copy-input", *flags])
        assert res.exit_code == 0, res.output
        maps[name] = read_run_output(out).methods
    for method in ("rational", "batch"):
        on, off = maps["on"][method].final_map, maps["off"][method].final_map
        np.testing.assert_array_equal(on.ids, off.ids)
        np.testing.assert_array_equal(on.positions_xyz, off.positions_xyz)
        grown = np.linalg.eigvalsh(on.covariances - off.covariances)
        scale = np.linalg.eigvalsh(off.covariances)[:, -1:]
        assert (grown >= -1e-9 * scale).all()  # never narrower
        long = on.sightings >= 6
        assert long.any()
        widened = np.trace(on.covariances[long], axis1=1, axis2=2) > np.trace(
            off.covariances[long], axis1=1, axis2=2
        )
        assert widened.mean() > 0.9, method


def test_misfit_scaling_widens_covariances_of_ill_fitting_tracks_only(tmp_path: Path) -> None:
    """``--misfit-scaling`` (on by default) against ``--no-misfit-scaling``: the same
    estimates; each covariance scaled by μ ≥ 1, and μ > 1 for a few tracks only. And
    ``--misfit-weighting`` (off by default) moves ``batch``'s estimates only."""
    log = tmp_path / "sim.mcap"
    runner = CliRunner()
    sim_args = ["--seconds", "1.0", "--seed", "4", "--resolution", "320x240"]
    assert runner.invoke(main, ["simulate", str(log), *sim_args]).exit_code == 0
    maps = {}
    runs = (("on", []), ("off", ["--no-misfit-scaling"]), ("weighted", ["--misfit-weighting"]))
    for name, flags in runs:
        out = tmp_path / f"{name}.mcap"
        args = ["run", str(log), "-o", str(out), "--method", "rational", "--method", "batch"]
        res = runner.invoke(main, [*args, "--max-features", "120", "--quiet", *flags])
        assert res.exit_code == 0, res.output
        maps[name] = read_run_output(out).methods
    for method in ("rational", "batch"):
        on, off = maps["on"][method].final_map, maps["off"][method].final_map
        np.testing.assert_array_equal(on.positions_xyz, off.positions_xyz)
        mu = np.trace(on.covariances, axis1=1, axis2=2) / np.trace(
            off.covariances, axis1=1, axis2=2
        )
        np.testing.assert_allclose(on.covariances, mu[:, None, None] * off.covariances, rtol=1e-9)
        assert (mu >= 1.0 - 1e-12).all()
        assert 0 < np.mean(mu > 1.0 + 1e-9) < 0.3, method
    # --misfit-weighting: batch's estimates only (the filters do not weigh by the misfit)
    weighted = maps["weighted"]
    np.testing.assert_array_equal(
        weighted["rational"].final_map.positions_xyz,
        maps["on"]["rational"].final_map.positions_xyz,
    )
    moved = np.abs(
        weighted["batch"].final_map.positions_xyz - maps["on"]["batch"].final_map.positions_xyz
    ).max(axis=1)
    assert 0 < np.mean(moved > 0) < 1
