"""``--method batch`` end to end, and ``ratkf eval``'s gap to it (issue 20).

A short simulated corridor, run with ``rational`` and ``batch``; the gap figures are
checked against a direct computation from the output decoded with mcap + mcap_ros2.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ratkf_cli.cli import main
from ratkf_cli.estimation import FLAG_NOT_CONVERGED
from ratkf_cli.evaluation import gaps_without_truth, read_run_output


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("gap") / "short.mcap"
    args = ["simulate", str(path), "--seconds", "3", "--fps", "10", "--seed", "3"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    return path


@pytest.fixture(scope="module")
def out(log: Path) -> Path:
    path = log.with_name("short_out.mcap")
    args = ["run", str(log), "-o", str(path), "--method", "rational", "--method", "batch"]
    result = CliRunner().invoke(main, [*args, "--quiet"])
    assert result.exit_code == 0, result.output
    return path


def _decoded(path: Path) -> dict[str, Any]:
    maps: dict[str, Any] = {}
    landmarks: dict[str, list[Any]] = {}
    updates: list[Any] = []
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, ch, _m, msg in reader.iter_decoded_messages(log_time_order=True):
            parts = ch.topic.split("/")
            if len(parts) == 4 and parts[3] == "map":
                maps[parts[2]] = msg  # the last one wins
            elif len(parts) == 4 and parts[3] in ("landmarks", "retired"):
                landmarks.setdefault(f"{parts[2]}/{parts[3]}", []).extend(msg.landmarks)
            elif ch.topic == "/ratkf/batch/diagnostics":
                updates.extend(msg.updates)
    return {"maps": maps, "landmarks": landmarks, "updates": updates}


def _arrays(msg: Any) -> dict[int, tuple[np.ndarray, np.ndarray, int, int]]:
    return {
        int(lm.id): (
            np.array([lm.position.x, lm.position.y, lm.position.z]),
            np.array(lm.covariance).reshape(3, 3),
            int(lm.updates),
            int(lm.sightings),
        )
        for lm in msg.landmarks
    }


def test_batch_output_follows_the_contract(out: Path) -> None:
    d = _decoded(out)
    batch = _arrays(d["maps"]["batch"])
    rational = _arrays(d["maps"]["rational"])
    assert set(batch) == set(rational)  # every landmark once, the same tracks
    solved = [k for k, v in batch.items() if v[2] > 0]
    assert len(solved) > 0.5 * len(batch)
    for k in solved:
        X, C, n_upd, n_seen = batch[k]
        assert n_upd == n_seen and np.isfinite(X).all()
        np.testing.assert_allclose(C, C.T, atol=1e-15)
        assert np.linalg.eigvalsh(C).min() > 0
    # tracks that ended were published when they ended (retired), as LOST, solved from
    # all their sightings, and got diagnostics
    lost = {int(lm.id) for lm in d["landmarks"]["batch/retired"] if lm.status == 1}
    assert lost and lost <= {int(u.landmark_id) for u in d["updates"]}
    flags = np.array([u.flags for u in d["updates"]])
    assert ((flags & ~np.uint8(FLAG_NOT_CONVERGED | 8)) == 0).all()
    assert all(u.r == 1.0 for u in d["updates"])
    for topic in ("cloud", "ellipsoids", "diagnostics"):
        with out.open("rb") as f:
            reader = make_reader(f)
            assert any(
                ch.topic == f"/ratkf/batch/{topic}"
                for _s, ch, _m in reader.iter_messages(topics=[f"/ratkf/batch/{topic}"])
            ), topic


def _direct_gap(out: Path, log: Path) -> dict[str, float]:
    """The σ distance computed from the decoded maps only."""
    d = _decoded(out)
    batch, rational = _arrays(d["maps"]["batch"]), _arrays(d["maps"]["rational"])
    dist = []
    for k, (Xb, Cb, n_upd, n_seen) in batch.items():
        if n_upd == 0 or n_seen < 6 or k not in rational:
            continue
        diff = rational[k][0] - Xb
        dist.append(float(np.sqrt(diff @ np.linalg.solve(Cb, diff))))
    return {"compared": len(dist), "median": float(np.median(dist))}


def test_eval_reports_the_gap_to_batch(out: Path, log: Path) -> None:
    truth = log.with_name(log.name + ".truth.json")
    result = CliRunner().invoke(main, ["eval", str(out), "--truth", str(truth), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    by_name = {m["method"]: m for m in doc["methods"]}
    assert by_name["batch"]["gap_to_batch"] is None
    gap = by_name["rational"]["gap_to_batch"]
    direct = _direct_gap(out, log)
    assert gap["compared"] == direct["compared"] > 20
    assert gap["median_sigma_distance"] == pytest.approx(direct["median"], rel=1e-6)
    assert 0 < gap["scored"] <= gap["compared"]
    assert gap["median_error_ratio"] > 0.5 and gap["p90_error_ratio"] >= gap["median_error_ratio"]
    # the table has the gap columns, batch is the reference
    result = CliRunner().invoke(main, ["eval", str(out), "--truth", str(truth)])
    lines = result.output.splitlines()
    assert any("err/batch" in line and "σ to batch" in line for line in lines)
    assert any(line.startswith("batch ") and " ref" in line for line in lines)
    # the same distance without truth
    no_truth = gaps_without_truth(read_run_output(out, ()))
    assert set(no_truth) == {"rational"}
    g = no_truth["rational"]
    assert g.median_error_ratio is None and g.scored == 0
    assert g.median_sigma_distance == pytest.approx(direct["median"], rel=1e-6)


def test_eval_reports_the_nees_rise_over_the_log(out: Path, log: Path) -> None:
    """``nees_rise``: the ANEES of the landmarks first seen in the last quarter of the log
    over the first quarter's, recomputed here from the decoded final map and the truth."""
    from ratkf_cli.evaluation.metrics import nees, quarter_anees
    from ratkf_cli.simulate.truth import SceneTruth

    truth = log.with_name(log.name + ".truth.json")
    # the recomputation below scores every ray cast (the depth-edge test has its own tests)
    args = ["eval", str(out), "--truth", str(truth), "--json", "--edge-radius", "0"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    m = {m["method"]: m for m in json.loads(result.output)["methods"]}["rational"]
    t = read_run_output(out).methods["rational"].final_map
    true = SceneTruth.load(truth).true_points(t.first_stamp_ns, t.first_uv.astype(np.float64))
    keep = (t.sightings >= 6) & np.isfinite(true).all(axis=1)
    ne = nees(t.positions_xyz[keep] - true[keep], t.covariances[keep])
    first, last = quarter_anees(ne, t.first_stamp_ns[keep])
    assert m["anees_first_quarter"] == pytest.approx(first, rel=1e-9)
    assert m["anees_last_quarter"] == pytest.approx(last, rel=1e-9)
    assert m["nees_rise"] == pytest.approx(last / first, rel=1e-12)
    table = CliRunner().invoke(main, ["eval", str(out), "--truth", str(truth)])
    assert "q4/q1" in table.output


def test_quarter_anees_splits_by_first_stamp() -> None:
    from ratkf_cli.evaluation.metrics import quarter_anees

    stamps = np.arange(8, dtype=np.int64) * 10
    values = np.array([1.0, 3.0, 2.0, 2.0, 2.0, 2.0, 5.0, 7.0])
    assert quarter_anees(values, stamps) == (2.0, 6.0)  # stamps ≤ 17.5 and ≥ 52.5
    assert quarter_anees(np.zeros(0), np.zeros(0, dtype=np.int64)) == (None, None)
