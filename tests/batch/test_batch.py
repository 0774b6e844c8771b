"""``ratkf batch`` on four logs, one corrupt: process pool and a Dask LocalCluster."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from ratkf_cli.batch.jobs import is_complete_output
from ratkf_cli.batch.plan import _output_names
from ratkf_cli.cli import main

RUN_FLAGS = ["--max-features", "80", "--method", "ekf", "--method", "rational"]


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    """Every message as (topic, log time, bytes), in file order."""
    with path.open("rb") as f:
        return [
            (channel.topic, message.log_time, message.data)
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False)
        ]


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("batch_logs")
    made = {}
    for name, seed in (("alpha", 1), ("beta", 2), ("gamma", 3)):
        out = root / "day1" / f"{name}.mcap"
        out.parent.mkdir(exist_ok=True)
        result = CliRunner().invoke(
            main, ["simulate", str(out), "--seconds", "2", "--seed", str(seed)]
        )
        assert result.exit_code == 0, result.output
        made[name] = out
    corrupt = root / "day1" / "corrupt.mcap"
    data = made["alpha"].read_bytes()
    corrupt.write_bytes(data[: len(data) // 2])
    made["corrupt"] = corrupt
    return made


@pytest.fixture(scope="module")
def serial(logs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("serial")
    outs = {}
    for name in ("alpha", "beta", "gamma"):
        out = root / f"{name}.mcap"
        result = CliRunner().invoke(
            main, ["run", str(logs[name]), "-o", str(out), "-q", *RUN_FLAGS]
        )
        assert result.exit_code == 0, result.output
        outs[name] = out
    return outs


@pytest.mark.parametrize(
    "executor", [["--workers", "2"], ["--scheduler", "local", "--workers", "2"]]
)
def test_batch_matches_serial_runs_and_reports_the_corrupt_log(
    logs: dict[str, Path], serial: dict[str, Path], tmp_path: Path, executor: list[str]
) -> None:
    if "--scheduler" in executor:
        pytest.importorskip("distributed", reason="Dask distributed is not installed")
    outdir = tmp_path / "results"
    pattern = str(logs["alpha"].parent / "*.mcap")
    result = CliRunner().invoke(
        main, ["batch", pattern, "-o", str(outdir), "-q", *executor, *RUN_FLAGS]
    )
    assert result.exit_code == 1
    assert "Error: 1 of 4 inputs failed" in result.output
    report = json.loads((outdir / "summary.json").read_text())
    status = {Path(j["input"]).stem: j for j in report["jobs"]}
    assert {k: v["status"] for k, v in status.items()} == {
        "alpha": "ok",
        "beta": "ok",
        "corrupt": "failed",
        "gamma": "ok",
    }
    assert "corrupt.mcap" in status["corrupt"]["error"]
    assert status["alpha"]["images"] == 20
    assert set(status["alpha"]["landmarks"]) == {"ekf", "rational"}
    assert status["alpha"]["diverged"]["rational"] == 0
    for name in ("alpha", "beta", "gamma"):
        assert _messages(outdir / f"{name}.mcap") == _messages(serial[name])
    assert not (outdir / "corrupt.mcap").exists()


def test_complete_outputs_are_skipped_unless_forced(logs: dict[str, Path], tmp_path: Path) -> None:
    outdir = tmp_path / "results"
    args = [
        "batch",
        str(logs["beta"]),
        "-o",
        str(outdir),
        "--workers",
        "1",
        "--json",
        "--no-copy-input",
        "--max-features",
        "40",
    ]

    def summary(*extra: str) -> dict[str, object]:
        lines = CliRunner().invoke(main, [*args, *extra]).output.splitlines()
        last: dict[str, object] = json.loads(lines[-1])  # --json: one line per job, then this
        assert last["event"] == "summary"
        return last

    first = summary()
    assert first["counts"] == {"ok": 1, "skipped": 0, "failed": 0}
    assert is_complete_output(outdir / "beta.mcap")
    second = summary()
    assert second["counts"] == {"ok": 0, "skipped": 1, "failed": 0}
    third = summary("--force")
    assert third["counts"] == {"ok": 1, "skipped": 0, "failed": 0}
    assert third["jobs"][0]["reason"] == "--force"


def test_a_truncated_output_is_not_complete(logs: dict[str, Path], tmp_path: Path) -> None:
    partial = tmp_path / "x.mcap"
    data = logs["alpha"].read_bytes()
    partial.write_bytes(data[: len(data) - 100])
    assert not is_complete_output(partial)
    assert not is_complete_output(tmp_path / "missing.mcap")
    # a complete MCAP that ratkf did not write is not a finished ratkf output either
    assert not is_complete_output(logs["alpha"])


def test_output_names_are_unique_and_independent_of_order(tmp_path: Path) -> None:
    a = tmp_path / "a" / "run.bag"
    b = tmp_path / "b" / "run.bag"
    c = tmp_path / "b" / "run.mcap"
    d = tmp_path / "bag_dir"
    names = _output_names([a, b, c, d])
    # three inputs named "run": qualified by their folder; b/run.bag and b/run.mcap still
    # collide, so both get a hash of their absolute path
    assert names[0] == "a__run.mcap" and names[3] == "bag_dir.mcap"
    assert re.fullmatch(r"b__run__[0-9a-f]{8}\.mcap", names[1])
    assert re.fullmatch(r"b__run__[0-9a-f]{8}\.mcap", names[2])
    assert len(set(names)) == 4
    assert _output_names([d, c, b, a]) == list(reversed(names))


def test_missing_dask_or_bad_scheduler_is_one_error_line(
    logs: dict[str, Path], tmp_path: Path
) -> None:
    pytest.importorskip("distributed")
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        result = CliRunner().invoke(
            main,
            ["batch", str(logs["beta"]), "-o", str(tmp_path), "--scheduler", "tcp://127.0.0.1:9"],
        )
    assert result.exit_code == 1
    assert result.output.strip().splitlines()[-1].startswith("Error: cannot reach Dask scheduler")
