"""``ratkf batch`` reruns: kept results, stale outputs, interrupted batches (pool and Dask)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, TypeVar

import pytest
from click.testing import CliRunner

import ratkf_cli
from ratkf_cli.batch import plan_jobs, run_batch
from ratkf_cli.cli import main
from ratkf_cli.cli.run import build_run_config
from ratkf_cli.config import RunConfig

J = TypeVar("J")
R = TypeVar("R")

FAST = ["--max-features", "40"]

#: The process pool; the Dask executor has one test of its own (each of its batches
#: starts a LocalCluster, seconds each).
POOL = [pytest.param(["--workers", "2"], id="pool")]

#: Fields that differ between a run and a rerun of the same job by design.
RUN_ONLY = ("duration_s", "status", "reason")


def _skip_without_dask(executor: list[str]) -> None:
    if "--scheduler" in executor:
        pytest.importorskip("distributed", reason="Dask distributed is not installed")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("fleet")
    logs = []
    for name, seed in (("north", 4), ("south", 5), ("west", 6)):
        out = root / f"{name}.mcap"
        result = CliRunner().invoke(
            main, ["simulate", str(out), "--seconds", "1.5", "--seed", str(seed)]
        )
        assert result.exit_code == 0, result.output
        logs.append(out)
    return logs


def batch_json(*args: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run ``ratkf batch ARGS --json``: the per-job lines and the final summary."""
    result = CliRunner().invoke(main, ["batch", *args, "--json"])
    assert result.exit_code == 0, result.output
    lines = [json.loads(line) for line in result.output.splitlines()]
    assert [d["event"] for d in lines] == ["job"] * (len(lines) - 1) + ["summary"]
    return lines[:-1], lines[-1]


def jobs_by_name(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {Path(j["output"]).name: j for j in summary["jobs"]}


def without(job: dict[str, Any], *keys: str) -> dict[str, Any]:
    return {k: v for k, v in job.items() if k not in keys}


@pytest.mark.parametrize("executor", POOL)
def test_rerun_keeps_every_field_of_every_job(
    fleet: list[Path], tmp_path: Path, executor: list[str]
) -> None:
    _skip_without_dask(executor)
    out = tmp_path / "out"
    args = [*map(str, fleet), "-o", str(out), *executor, *FAST]
    lines, first = batch_json(*args)
    assert first["complete"] and first["counts"] == {"ok": 3, "skipped": 0, "failed": 0}
    assert sorted(Path(d["output"]).name for d in lines) == sorted(jobs_by_name(first))
    assert {j["reason"] for j in first["jobs"]} == {"no output yet"}
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk == without(first, "event")

    lines, second = batch_json(*args)
    assert second["counts"] == {"ok": 0, "skipped": 3, "failed": 0}
    assert len(lines) == 3
    for name, job in jobs_by_name(second).items():
        before = jobs_by_name(first)[name]
        assert job["status"] == "skipped" and job["reason"] == "complete"
        # every field kept, the run's duration too; the per-method figures are those of
        # `ratkf run --json` (a health verdict added there flows through)
        assert without(job, "status", "reason") == without(before, "status", "reason")
        assert job["images"] > 0 and job["methods"]["rational"]["landmarks"] > 0
    assert json.loads((out / "summary.json").read_text()) == without(second, "event")
    table = CliRunner().invoke(main, ["batch", *args])
    assert table.exit_code == 0 and table.output.count("skipped (complete)") == 3


@pytest.mark.parametrize("executor", POOL)
def test_changed_manifest_option_reruns_exactly_that_job(
    fleet: list[Path], tmp_path: Path, executor: list[str]
) -> None:
    _skip_without_dask(executor)
    manifest = tmp_path / "fleet.toml"

    def write(west_depth: float) -> None:
        manifest.write_text(
            "[defaults]\nmax-features = 40\n"
            + "".join(
                f'[[log]]\ninput = "{p}"\ninit-depth = {west_depth if p.stem == "west" else 3.0}\n'
                for p in fleet
            )
        )

    out = tmp_path / "out"
    write(3.0)
    _, first = batch_json("--manifest", str(manifest), "-o", str(out), *executor)
    assert first["counts"]["ok"] == 3
    write(5.0)
    _, second = batch_json("--manifest", str(manifest), "-o", str(out), *executor)
    jobs = jobs_by_name(second)
    assert {n: j["status"] for n, j in jobs.items()} == {
        "north.mcap": "skipped",
        "south.mcap": "skipped",
        "west.mcap": "ok",
    }
    assert jobs["west.mcap"]["reason"].startswith("options changed: filter.init_depth_m 3.0 -> 5.0")
    assert jobs["west.mcap"]["options_sha256"] != jobs_by_name(first)["west.mcap"]["options_sha256"]
    # the same change on the command line is under the manifest's: nothing reruns
    _, third = batch_json("--manifest", str(manifest), "-o", str(out), "--init-depth", "7")
    assert third["counts"] == {"ok": 0, "skipped": 3, "failed": 0}
    table = CliRunner().invoke(
        main, ["batch", str(fleet[0]), "-o", str(out), "--init-depth", "2", *FAST]
    )
    assert "rerun: options changed: filter.init_depth_m 3.0 -> 2.0" in table.output


def test_touched_or_rewritten_input_is_rerun(fleet: list[Path], tmp_path: Path) -> None:
    logs = []
    for p in fleet[:2]:
        logs.append(tmp_path / p.name)
        logs[-1].write_bytes(p.read_bytes())
    out = tmp_path / "out"
    args = [*map(str, logs), "-o", str(out), "--workers", "1", *FAST]
    batch_json(*args)
    st = logs[0].stat()
    os.utime(logs[0], ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    _, second = batch_json(*args)
    jobs = jobs_by_name(second)
    assert jobs[logs[0].name]["status"] == "ok"
    assert jobs[logs[0].name]["reason"] == "input changed: modified since the output was made"
    assert jobs[logs[1].name]["status"] == "skipped"

    # --check-content: a touch is no change, other bytes are
    _, third = batch_json(*args, "--check-content")
    assert jobs_by_name(third)[logs[0].name]["reason"].startswith("input changed: no content hash")
    os.utime(logs[0], ns=(st.st_atime_ns, st.st_mtime_ns + 2_000_000_000))
    _, fourth = batch_json(*args, "--check-content")
    assert jobs_by_name(fourth)[logs[0].name]["status"] == "skipped"
    logs[1].write_bytes(fleet[2].read_bytes())
    _, fifth = batch_json(*args, "--check-content")
    assert jobs_by_name(fifth)[logs[1].name]["reason"] == "input changed: other content"
    assert jobs_by_name(fifth)[logs[0].name]["status"] == "skipped"


def _template() -> RunConfig:
    """The options of ``ratkf run --max-features 40`` (input and output set per job)."""
    return build_run_config(
        Path("<batch>"),
        Path("<batch>.mcap"),
        force=False,
        methods=("rational",),
        init_depth=3.0,
        init_depth_sigma=None,
        pixel_sigma=1.0,
        camera_topic=None,
        pose_topic=None,
        extrinsics=None,
        max_features=40,
        map_every=10,
        max_pose_gap=0.5,
        no_copy_input=False,
    )


class InlineExecutor:
    """Runs the jobs in this process, one after the other (so a patched version applies)."""

    description = "inline"
    shares_cwd = True

    def run_unordered(self, fn: Callable[[J], R], jobs: Sequence[J]) -> Iterator[tuple[int, R]]:
        for i, job in enumerate(jobs):
            yield i, fn(job)


def test_outputs_of_another_ratkf_version_are_rerun(
    fleet: list[Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    template = _template()
    jobs = plan_jobs([str(fleet[0])], out, template)
    with monkeypatch.context() as patch:
        for module in ("ratkf_cli.provenance", "ratkf_cli.batch.jobs", "ratkf_cli.batch.freshness"):
            patch.setattr(f"{module}.__version__", "0.0.1")
        old = run_batch(jobs, out, InlineExecutor())
    assert old.results[0].status == "ok"
    _, summary = batch_json(str(fleet[0]), "-o", str(out), "--workers", "1", *FAST)
    job = summary["jobs"][0]
    assert job["status"] == "ok"
    assert job["reason"] == f"output made by ratkf 0.0.1, this is {ratkf_cli.__version__}"


def _wait_for(condition: Callable[[], bool], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def _finished(path: Path) -> int:
    """Jobs done by the batch that is running (0 while summary.json is an earlier one's)."""
    try:
        report = json.loads(path.read_text())
        return 0 if report["complete"] else int(report["counts"]["ok"])
    except (OSError, ValueError, KeyError):
        return 0


def _interrupt_after_first_job(out: Path, args: list[str]) -> None:
    """Start ``ratkf batch ARGS -o OUT`` in a process, SIGTERM it once a job is done."""
    root = Path(ratkf_cli.__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    process = subprocess.Popen(
        [sys.executable, "-m", "ratkf_cli", "batch", *args, "-o", str(out), "-q"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        _wait_for(lambda: _finished(out / "summary.json") >= 1, timeout_s=120)
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == 128 + signal.SIGTERM, stderr
    partial = json.loads((out / "summary.json").read_text())
    assert partial["complete"] is False and partial["counts"]["pending"] >= 1
    assert not list(out.glob("*.partial"))


def assert_same_results(resumed: dict[str, Any], uninterrupted: dict[str, Any]) -> None:
    """Every field of every job equal but the duration, status and reason."""
    statuses = [j["status"] for j in resumed["jobs"]]
    assert "skipped" in statuses and "ok" in statuses
    a, b = jobs_by_name(resumed), jobs_by_name(uninterrupted)
    assert a.keys() == b.keys()
    for name in a:
        assert without(a[name], *RUN_ONLY, "output") == without(b[name], *RUN_ONLY, "output")
    assert resumed["complete"] and resumed["counts"]["failed"] == 0


def test_interrupted_batch_resumes_to_the_uninterrupted_summary(
    fleet: list[Path], tmp_path: Path
) -> None:
    executor = ["--workers", "1"]  # one worker: the jobs finish one after the other
    whole = tmp_path / "whole"
    _, uninterrupted = batch_json(*map(str, fleet), "-o", str(whole), *executor, *FAST)
    out = tmp_path / "out"
    _interrupt_after_first_job(out, [*map(str, fleet), *executor, *FAST])
    _, resumed = batch_json(*map(str, fleet), "-o", str(out), *executor, *FAST)
    assert_same_results(resumed, uninterrupted)


def test_the_dask_executor_resumes_and_reruns_like_the_pool(
    fleet: list[Path], tmp_path: Path
) -> None:
    """Kept results, a changed manifest option, an interrupted batch, on Dask (one test).

    The batches connect to one LocalCluster started here, as starting one takes seconds;
    the interrupted batch starts its own (``--scheduler local``), whose workers stop with it.
    """
    distributed = pytest.importorskip("distributed", reason="Dask distributed is not installed")
    manifest = tmp_path / "fleet.toml"
    cluster = distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    )
    address = cluster.scheduler_address

    def write(west_depth: float, scheduler: str = address) -> list[str]:
        manifest.write_text(
            "[defaults]\nmax-features = 40\n"
            + "".join(
                f'[[log]]\ninput = "{p}"\ninit-depth = {west_depth if p.stem == "west" else 3.0}\n'
                for p in fleet
            )
        )
        return ["--manifest", str(manifest), "--scheduler", scheduler, "--workers", "1"]

    try:
        out = tmp_path / "out"
        _, first = batch_json(*write(3.0), "-o", str(out))
        assert first["counts"] == {"ok": 3, "skipped": 0, "failed": 0}
        assert first["executor"] == f"dask {address}"
        _, kept = batch_json(*write(3.0), "-o", str(out))
        for name, job in jobs_by_name(kept).items():
            assert job["status"] == "skipped" and job["reason"] == "complete"
            before = jobs_by_name(first)[name]
            assert without(job, "status", "reason") == without(before, "status", "reason")
        _, changed = batch_json(*write(5.0), "-o", str(out))
        assert [j["status"] for j in changed["jobs"]] == ["skipped", "skipped", "ok"]
        assert changed["jobs"][2]["reason"].startswith("options changed: filter.init_depth_m 3.0")

        # back to the first options, everything forced, stopped after one job, resumed
        _interrupt_after_first_job(out, [*write(3.0, "local"), "--force"])
        stopped = json.loads((out / "summary.json").read_text())
        assert stopped["executor"] == "dask local cluster (1 workers)"
        _, resumed = batch_json(*write(3.0), "-o", str(out))
        assert_same_results(resumed, first)
    finally:
        cluster.close()


def test_interrupted_records_are_pending(fleet: list[Path], tmp_path: Path) -> None:
    """A batch stopped by an exception writes what it finished and marks the rest pending."""

    class Stops(InlineExecutor):
        def run_unordered(self, fn: Callable[[J], R], jobs: Sequence[J]) -> Iterator[tuple[int, R]]:
            yield 0, fn(jobs[0])
            raise KeyboardInterrupt

    out = tmp_path / "out"
    template = _template()
    with pytest.raises(KeyboardInterrupt):
        run_batch(plan_jobs([str(p) for p in fleet], out, template), out, Stops())
    report = json.loads((out / "summary.json").read_text())
    assert report["complete"] is False
    assert report["counts"] == {"ok": 1, "skipped": 0, "failed": 0, "pending": 2}
