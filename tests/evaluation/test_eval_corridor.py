"""``ratkf eval`` on the bundled corridor: figures checked against a direct computation.

The direct computation decodes the output with mcap + mcap_ros2 and takes the truth from
``SceneTruth`` (the simulator's own ray cast); none of ``ratkf_cli.evaluation`` is used.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from ratkf_cli.cli import main
from ratkf_cli.simulate.truth import SceneTruth, default_truth_path

MIN_SIGHTINGS = 6


@pytest.fixture(scope="module")
def corridor_out(corridor_ekf_rational: Path) -> Path:
    return corridor_ekf_rational


@pytest.fixture(scope="module")
def eval_json(corridor_out: Path, sample_log: Path) -> dict[str, Any]:
    truth = default_truth_path(sample_log)
    result = CliRunner().invoke(main, ["eval", str(corridor_out), "--truth", str(truth), "--json"])
    assert result.exit_code == 0, result.output
    doc: dict[str, Any] = json.loads(result.output)
    return doc


@pytest.fixture(scope="module")
def scene_report(
    corridor_out: Path, sample_log: Path, tmp_path_factory: pytest.TempPathFactory
) -> Any:
    """One library evaluation with plots, shared by the plot and points tests."""
    from ratkf_cli.evaluation import EvalConfig, evaluate

    plots = tmp_path_factory.mktemp("plots")
    return evaluate(EvalConfig(corridor_out, default_truth_path(sample_log), plot_dir=plots))


def _ns(t: Any) -> int:
    return int(t.sec) * 10**9 + int(t.nanosec)


def _depth_edge(truth: SceneTruth, first: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Landmarks with two 4-adjacent pixels of the 7×7 block around the first pixel whose
    true depths differ by more than 10 % of the nearer (eval's default depth-edge test)."""
    dv, du = np.mgrid[-3:4, -3:4]  # rows v, columns u
    px = uv[:, None, :] + np.stack([du.ravel(), dv.ravel()], axis=1)[None]
    z = truth.true_depths(np.repeat(first, 49), px.reshape(-1, 2)).reshape(-1, 7, 7)
    with np.errstate(invalid="ignore"):
        jump_u = np.abs(np.diff(z, axis=2)) > 0.1 * np.minimum(z[:, :, 1:], z[:, :, :-1])
        jump_v = np.abs(np.diff(z, axis=1)) > 0.1 * np.minimum(z[:, 1:], z[:, :-1])
    edge: np.ndarray = jump_u.any(axis=(1, 2)) | jump_v.any(axis=(1, 2))
    return edge


def _direct(out: Path, sample_log: Path) -> dict[str, dict[str, float]]:
    maps: dict[str, Any] = {}
    diag: dict[str, list[tuple[float, int]]] = {}
    poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    with out.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, ch, _m, msg in reader.iter_decoded_messages(log_time_order=True):
            parts = ch.topic.split("/")
            if ch.topic == "/ratkf/camera_pose":
                p, o = msg.pose.position, msg.pose.orientation
                R = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()
                poses[_ns(msg.header.stamp)] = (np.array([p.x, p.y, p.z]), R)
            elif len(parts) == 4 and parts[3] == "map":
                maps[parts[2]] = msg  # the last one wins: the final map
            elif len(parts) == 4 and parts[3] == "diagnostics":
                diag.setdefault(parts[2], []).extend((u.r, u.flags) for u in msg.updates)
    truth = SceneTruth.load(default_truth_path(sample_log))
    bound = chi2.ppf(0.997, 3)
    figures = {}
    for method, arr in maps.items():
        L = arr.landmarks
        pos = np.array([[lm.position.x, lm.position.y, lm.position.z] for lm in L])
        cov = np.array([lm.covariance for lm in L]).reshape(-1, 3, 3)
        first = np.array([_ns(lm.first_stamp) for lm in L], dtype=np.int64)
        uv = np.array([[lm.first_u, lm.first_v] for lm in L], dtype=np.float64)
        sightings = np.array([lm.sightings for lm in L])
        status = np.array([lm.status for lm in L])
        z_first = np.array(
            [
                (poses[int(t)][1].T @ (x - poses[int(t)][0]))[2]
                for t, x in zip(first, pos, strict=True)
            ]
        )
        keep = sightings >= MIN_SIGHTINGS
        edge = keep & _depth_edge(truth, first, uv)
        keep &= ~edge
        true_pts = truth.true_points(first[keep], uv[keep])
        true_z = truth.true_depths(first[keep], uv[keep])
        d = pos[keep] - true_pts
        err = np.linalg.norm(d, axis=1)
        rel = err / true_z
        nees = np.einsum("ni,nij,nj->n", d, np.linalg.inv(cov[keep]), d)
        upd = np.array(diag[method])
        applied = upd[:, 0] > 0
        corrected = applied & ((upd[:, 1].astype(int) & 1) != 0)
        figures[method] = {
            "landmarks": len(L),
            "scored": int(keep.sum()),
            "no_truth": {"depth_edge": int(edge.sum())} if edge.any() else {},
            "median_error_m": float(np.median(err)),
            "p90_error_m": float(np.quantile(err, 0.9)),
            "median_rel_error": float(np.median(rel)),
            "p90_rel_error": float(np.quantile(rel, 0.9)),
            "gross_error_rate": float(np.mean(rel > 0.25)),
            "diverged": int((status == 2).sum()),
            "behind_camera": int((z_first <= 0).sum()),
            "integrity": float(np.mean(nees <= bound)),
            "anees": float(np.mean(nees)),
            "median_nees": float(np.median(nees)),
            "updates": int(applied.sum()),
            "correction_rate": float(corrected.sum() / applied.sum()),
            "mean_r": float(upd[applied, 0].mean()),
        }
    return figures


def test_eval_json_matches_a_direct_computation(
    corridor_out: Path, sample_log: Path, eval_json: dict[str, Any]
) -> None:
    direct = _direct(corridor_out, sample_log)
    got = {m["method"]: m for m in eval_json["methods"]}
    assert set(got) == {"ekf", "rational"}
    for method, want in direct.items():
        for key, value in want.items():
            assert got[method][key] == pytest.approx(value, rel=1e-6, abs=1e-12), (method, key)
    # the story of the paper, in figures
    assert got["rational"]["diverged"] == 0 and got["rational"]["behind_camera"] == 0
    assert got["ekf"]["diverged"] > 20 and got["ekf"]["behind_camera"] > 0
    assert got["rational"]["median_rel_error"] < 0.05
    assert got["rational"]["correction_rate"] > 0.05 and got["ekf"]["correction_rate"] == 0


def test_eval_json_has_stable_documented_keys(eval_json: dict[str, Any]) -> None:
    assert eval_json["schema"] == "ratkf-eval" and eval_json["schema_version"] == 1
    assert set(eval_json) == {
        "schema",
        "schema_version",
        "output",
        "truth",
        "min_sightings",
        "depth_edge",
        "gross_error_threshold",
        "integrity_probability",
        "nees_threshold",
        "methods",
        "plots",
        "notes",
    }
    assert eval_json["truth"]["kind"] == "scene" and eval_json["truth"]["camera_pose"] == "true"
    assert eval_json["nees_threshold"] == pytest.approx(chi2.ppf(0.997, 3))
    assert eval_json["depth_edge"] == {"radius_px": 3, "jump": 0.1}
    assert set(eval_json["methods"][0]) == {
        "method",
        "landmarks",
        "eligible",
        "scored",
        "no_truth",
        "median_error_m",
        "p90_error_m",
        "median_rel_error",
        "p90_rel_error",
        "gross_errors",
        "gross_error_rate",
        "diverged",
        "behind_camera",
        "integrity",
        "anees",
        "median_nees",
        "anees_first_quarter",
        "anees_last_quarter",
        "nees_rise",
        "updates",
        "corrected",
        "correction_rate",
        "mean_r",
        "gap_to_batch",
    }
    assert eval_json["methods"][0]["gap_to_batch"] is None  # no batch in this run
    readme = (Path(__file__).resolve().parents[2] / "formats" / "README.md").read_text()
    for key in eval_json["methods"][0]:
        assert f"`{key}`" in readme, key


def test_table_on_the_terminal(corridor_out: Path, sample_log: Path) -> None:
    truth = default_truth_path(sample_log)
    args = ["eval", str(corridor_out), "--truth", str(truth), "--method", "rational"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert any(line.startswith("method") and "ANEES" in line for line in lines)
    assert any(line.startswith("rational ") for line in lines)
    assert not any(line.startswith("ekf ") for line in lines)


def test_plots_exist_and_carry_data(corridor_out: Path, sample_log: Path, tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    from ratkf_cli.evaluation import EvalConfig, evaluate
    from ratkf_cli.evaluation.output_log import read_run_output
    from ratkf_cli.evaluation.plots import PLOT_FILES, build_figures

    config = EvalConfig(corridor_out, default_truth_path(sample_log), plot_dir=tmp_path / "p")
    report = evaluate(config)
    assert [p.name for p in report.plots] == list(PLOT_FILES)
    for path in report.plots:
        assert path.stat().st_size > 20_000, path
        img = mpimg.imread(path)
        assert img.shape[0] >= 400 and img.shape[1] >= 600, path
        ink = (img[..., :3] < 0.9).any(axis=2).mean()
        assert ink > 0.03, (path, ink)  # not a blank canvas
    run = read_run_output(corridor_out)
    for name, fig in build_figures(run, report.truth, report.scores, config):
        points = 0
        for ax in fig.axes:
            assert ax.get_xlabel() or ax.get_ylabel() or not ax.has_data(), name
            points += sum(len(line.get_xdata()) for line in ax.get_lines())
            points += sum(len(c.get_offsets()) for c in ax.collections)
            points += sum(len(patch.get_path().vertices) for patch in ax.patches)
        assert points > 20, name
        assert any(ax.get_xlabel() for ax in fig.axes), name
        fig.clf()


def test_plot_without_matplotlib_is_a_config_error(
    corridor_out: Path, sample_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    truth = default_truth_path(sample_log)
    args = ["eval", str(corridor_out), "--truth", str(truth), "--plot", str(tmp_path / "p")]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1
    assert result.output.strip() == (
        "Error: --plot needs matplotlib, which is not installed: install the plot extra: "
        "python -m pip install '.[plot]' in the ratkf clone"
    )


def test_points_truth_matches_by_first_ray(
    corridor_out: Path, scene_report: Any, eval_json: dict[str, Any], tmp_path: Path
) -> None:
    pts = scene_report.truth.points_w[scene_report.truth.valid]
    rng = np.random.default_rng(0)
    decoys = rng.uniform([-3, -1.5, 0], [10, 1.5, 2.5], size=(200, 3))
    csv = tmp_path / "points.csv"
    rows = "\n".join(
        f"{i},{x!r},{y!r},{z!r}" for i, (x, y, z) in enumerate(np.vstack([pts, decoys]).tolist())
    )
    csv.write_text("# surveyed points\nid,x,y,z\n" + rows + "\n")
    result = CliRunner().invoke(main, ["eval", str(corridor_out), "--truth", str(csv), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    assert doc["truth"]["kind"] == "points" and doc["truth"]["camera_pose"] == "run"
    scene = {m["method"]: m for m in eval_json["methods"]}
    for m in doc["methods"]:
        assert m["scored"] >= 0.97 * scene[m["method"]]["scored"]
        assert m["median_rel_error"] == pytest.approx(
            scene[m["method"]]["median_rel_error"], abs=0.003
        )


def test_errors_are_one_line(corridor_out: Path, sample_log: Path, tmp_path: Path) -> None:
    truth = str(default_truth_path(sample_log))
    runner = CliRunner()
    r = runner.invoke(main, ["eval", str(corridor_out), "--truth", truth, "--method", "ukf"])
    assert r.exit_code == 1
    assert r.output.strip() == (
        f"Error: {corridor_out}: method 'ukf' is not in the output (methods: ekf, rational)"
    )
    r = runner.invoke(main, ["eval", str(tmp_path / "none.mcap"), "--truth", truth])
    assert r.output.strip() == f"Error: {tmp_path / 'none.mcap'}: output log not found"
    r = runner.invoke(main, ["eval", str(corridor_out), "--truth", str(sample_log)])
    assert r.exit_code == 1
    assert "no depth image topic" in r.output and f"--truth {truth}" in r.output
    assert len(r.output.strip().splitlines()) == 1
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    r = runner.invoke(main, ["eval", str(corridor_out), "--truth", str(bad)])
    assert r.output.startswith(f"Error: {bad}: malformed points file")
    other = tmp_path / "other.truth.json"
    doc = json.loads(Path(truth).read_text())
    for p in doc["camera_poses"]:
        p["stamp_ns"] += 1
    other.write_text(json.dumps(doc))
    r = runner.invoke(main, ["eval", str(corridor_out), "--truth", str(other)])
    assert r.exit_code == 1 and "is it the truth of another log?" in r.output


def test_run_eval_truth_prints_the_table(short_sample_log: Path, tmp_path: Path) -> None:
    truth = str(default_truth_path(short_sample_log))
    args = ["run", str(short_sample_log), "-o", str(tmp_path / "o.mcap"), "--no-copy-input"]
    args += ["--max-features", "60", "--eval-truth", truth, "--json"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    assert doc["images_processed"] == 30
    assert doc["eval"]["methods"][0]["method"] == "rational"
    assert doc["eval"]["methods"][0]["scored"] > 50
    missing = ["run", str(short_sample_log), "-o", str(tmp_path / "p.mcap")]
    missing += ["--eval-truth", "nope.json"]
    result = CliRunner().invoke(main, missing)
    assert (
        result.exit_code == 1
        and result.output.strip() == "Error: nope.json: truth source not found"
    )
    assert not (tmp_path / "p.mcap").exists()
