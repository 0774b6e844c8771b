"""The benchmark scripts keep running (tiny sizes; the figures themselves are not tested)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "sample_logs" / "corridor.mcap"


def _run(*args: str, timeout: float = 120) -> str:
    res = subprocess.run(
        [sys.executable, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    return res.stdout


def test_filters_script_prints_every_method_and_filterpy() -> None:
    from ratkf_cli.estimation import METHODS

    out = _run("benchmarks/filters.py", "--sizes", "50", "--repeats", "2", "--filterpy-limit", "20")
    assert "filterpy-loop" in out
    assert "\nnumpy-batched " in out
    for method in METHODS:
        assert f"\n{method} " in out


def test_pipeline_bare_loop_reads_every_image() -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import pipeline as bench
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    images, seconds, _cpu = bench.bare_loop(ROOT / "sample_logs" / "corridor.mcap")
    assert images == 100
    assert seconds > 0
    assert bench.method_sets()[0] == ("rational",)


def test_pipeline_times_ratkf_run_with_its_own_defaults(tmp_path: Path) -> None:
    """pipeline.py's configuration is the command's: every flag it does not set at the
    default ``ratkf run`` shows in ``--help``."""
    from ratkf_cli.cli.run import run as run_command

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import pipeline as bench
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    log, out = ROOT / "sample_logs" / "corridor.mcap", tmp_path / "out.mcap"
    config = bench.run_config(log, out, ("rational", "ekf"), 3.0)
    defaults = {p.name: p.default for p in run_command.params}
    assert config.methods == ("rational", "ekf")
    assert (config.input_path, config.output_path) == (log, out)
    assert config.filter.init_depth_m == 3.0
    for flag in ("residual_scaling", "drift_consider", "misfit_scaling", "misfit_weighting"):
        assert getattr(config.filter, flag) is defaults[flag], flag
    assert config.filter.pixel_sigma_px == defaults["pixel_sigma"]


def test_numpy_batched_reference_is_the_ekf_update() -> None:
    """The plain stacked-numpy reference of filters.py computes what the ekf core does."""
    import dataclasses

    import numpy as np

    from ratkf_cli.estimation import FilterParams, make_filter
    from ratkf_cli.estimation.update import batch_update

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import filters as bench
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    scene = bench.Scene(200, frames=2, seed=3)
    params = FilterParams(gate_nis=None)
    bank = make_filter("ekf", params)
    bank.initialize(scene.ids, scene.first_px, scene.first_px, bench.K, scene.first)
    table = bank.table(scene.ids)
    pose = dataclasses.replace(scene.poses[1], covariance=None)
    x, P = bench.numpy_batched_step(
        table.positions_xyz, table.covariances, scene.obs[1], pose, params.pixel_sigma_px
    )
    core = batch_update(
        table.positions_xyz, table.covariances, scene.obs[1], bench.K, pose, params, rational=False
    )
    assert core.applied.all()
    np.testing.assert_allclose(x, core.positions_xyz, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(P, core.covariances, rtol=1e-6, atol=1e-12)
    assert not np.allclose(x, table.positions_xyz)  # the update moved the points


def test_ratios_are_medians_of_the_same_rounds() -> None:
    """A slow round costs both sides of a ratio: the median of per-round ratios ignores it."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import filters as bench
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    nan = float("nan")
    # the reference is 100x slower in every round; round 2 is 10x slower for both
    fast = bench.Timing(rate=1e6, core=nan, per_update_s=[1e-6, 1e-6, 1e-5], apart=False)
    ref = bench.Timing(rate=1e4, core=nan, per_update_s=[1e-4, 1e-4, 1e-3], apart=False)
    assert fast.times_faster_than(ref) == pytest.approx(100.0)
    # 200x slower in the same rounds, but its best round fell where the other was slow:
    # the best rates' ratio would say 100x
    a = bench.Timing(rate=1e6, core=nan, per_update_s=[1e-6, 2e-6, 2e-6, 2e-6, 2e-6], apart=False)
    b = bench.Timing(rate=1e4, core=nan, per_update_s=[4e-4, 4e-4, 4e-4, 4e-4, 1e-4], apart=False)
    assert a.times_faster_than(b) == pytest.approx(200.0)
    assert b.times_faster_than(a) == pytest.approx(1 / 200.0)
    # timed apart (pf): no common rounds, the best rates' ratio
    apart = bench.Timing(rate=2e6, core=nan, per_update_s=[5e-7], apart=True)
    assert apart.times_faster_than(ref) == pytest.approx(200.0)


def test_offline_script_prints_its_figures() -> None:
    out = _run("benchmarks/offline.py", "--landmarks", "300", "--sightings", "6", "--repeats", "1")
    for name in ("solve ", "solve+pose-cov ", "bank ", "bank+tails "):
        assert f"\n{name}" in out
    assert "converged 1.0000" in out


def test_trackers_script_prints_the_cost_ratio_to_klt(short_sample_log: Path) -> None:
    out = _run("benchmarks/trackers.py", str(short_sample_log), "--repeats", "1")
    assert f"{short_sample_log}: 30 images 640x480" in out
    assert "klt" in out and "\norb " in out and "x klt" in out


def test_tum_sequence_script_prints_the_figures() -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import tum_sequence as bench
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    if not (bench.DEFAULT / "rgb.txt").is_file():
        pytest.skip(f"TUM RGB-D folder {bench.DEFAULT} is absent")
    out = _run("benchmarks/tum_sequence.py", "--tracker", "klt")
    assert "seen in 4+ images" in out and "rational" in out and "ekf" in out


def test_scale_script_prints_every_figure(tmp_path: Path) -> None:
    out = _run(
        "benchmarks/scale.py",
        "--minutes",
        "0.05",
        "0.1",
        "--resolution",
        "64x48",
        "--dir",
        str(tmp_path),
        "--input",
        "not",
        timeout=300,  # two simulations and two runs, each in a fresh interpreter
    )
    lines = out.splitlines()
    assert any(line.startswith("minutes") and "last/first" in line for line in lines)
    rows = [line.split() for line in lines if line.strip().startswith(("0.05", "0.1 "))]
    assert [int(r[1]) for r in rows] == [15, 30]  # images of 3 s and 6 s at 5 fps
    assert "output bytes per image" in out and "peak RSS" in out and "CPU time per" in out
    if _instructions_counted():  # the load-independent figure, where the kernel allows it
        assert "main-thread instructions per image" in out
    assert sorted(p.name for p in tmp_path.glob("*.mcap")) == [
        "loop-0.05min-5fps-64x48.mcap",
        "loop-0.1min-5fps-64x48.mcap",
    ]  # the logs are kept for the next run, the outputs are not


def _instructions_counted() -> bool:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from thread_instructions import ThreadInstructions

        ThreadInstructions().close()
        return True
    except OSError:
        return False
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def _colmap_bench():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import colmap as bench
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return bench


def test_colmap_benchmark_camera_and_ratkf_figures(short_sample_log: Path, tmp_path: Path) -> None:
    """COLMAP's camera gets the (0.5, 0.5) pixel centre; ratkf's side is scored from a run."""
    import numpy as np

    from ratkf_cli.geometry.camera import CameraModel
    from ratkf_cli.simulate.truth import SceneTruth

    bench = _colmap_bench()
    K = np.array([[480.0, 0, 319.5], [0, 470.0, 239.5], [0, 0, 1]])
    model, params = bench.colmap_camera(CameraModel(640, 480, K, [-0.25, 0.08, 1e-3, 0, 0.01]))
    assert model == "FULL_OPENCV" and params[:4] == [480.0, 470.0, 320.0, 240.0]
    assert params[4:] == [-0.25, 0.08, 1e-3, 0.0, 0.01, 0.0, 0.0, 0.0]
    fish = CameraModel(640, 480, K, [0.1, 0.01, 0.0, 0.0], distortion_model="equidistant")
    assert bench.colmap_camera(fish)[0] == "OPENCV_FISHEYE"
    out = tmp_path / "out.mcap"
    wall = bench.run_ratkf(
        short_sample_log, out, ["--method", "rational", "--method", "refined"], 1
    )
    figs = bench.ratkf_figures(out, SceneTruth.load(Path(f"{SAMPLE}.truth.json")), "x", wall)
    by = {f.tool: f for f in figs}
    assert set(by) == {"ratkf x: rational", "ratkf x: refined"}
    assert 0 < by["ratkf x: refined"].landmarks < by["ratkf x: rational"].landmarks
    assert 0 < by["ratkf x: refined"].median_rel < 0.05
    assert "| 0.50 |" in by["ratkf x: refined"].row(
        bench.MapFigures("COLMAP", 2 * by["ratkf x: refined"].landmarks, 0.01, 0.02, wall)
    )


def test_colmap_benchmark_says_how_to_install_pycolmap(monkeypatch: pytest.MonkeyPatch) -> None:
    bench = _colmap_bench()
    monkeypatch.setitem(sys.modules, "pycolmap", None)  # import fails as when absent
    with pytest.raises(SystemExit, match=r"pip install 'ratkf\[bench\]'"):
        bench.run_colmap(Path("log.mcap"), Path("out.mcap"), Path("."))
