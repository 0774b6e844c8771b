"""Signals at random moments of ``run``, ``convert``, ``simulate`` and ``batch`` (issue 23).

Whenever SIGINT (to the process group, as Ctrl-C does) or SIGTERM (to the process, as
``kill`` does) lands, from interpreter start-up to the last byte of the summary: no
``.partial`` file or directory is left, no traceback is printed, the exit status is 0,
130 or 143 (or death by the signal itself when it lands before the interpreter has run
any of ratkf, or after the command, as the interpreter shuts down), an exit 0 has its
complete output, and any output present is complete. One exception is CPython's: a SIGINT
while the interpreter imports ``site`` is its "Fatal Python error: init_import_site"
(exit 1, a traceback of site), before any ratkf code runs; nothing is written then.

The default suite signals ``run`` and ``batch`` at two moments each; ``RATKF_STRESS_COUNT=200``
signals each at that many random moments (slow: about 200 x 4 runs of 1-3 s).
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from ratkf_cli.batch.jobs import is_complete_output

ROOT = Path(__file__).resolve().parents[2]
FULL_COUNT = int(os.environ.get("RATKF_STRESS_COUNT", "0"))
COMMANDS = ("run", "convert", "simulate", "batch")


def _command(name: str, log: Path, out: Path) -> list[str]:
    """The command line of ``name`` writing into the directory ``out``."""
    ratkf = [sys.executable, "-m", "ratkf_cli"]
    if name == "run":
        return [*ratkf, "run", str(log), "-o", str(out / "out.mcap"), "--quiet"]
    if name == "convert":
        return [*ratkf, "convert", str(log), str(out / "out.mcap")]
    if name == "simulate":
        return [*ratkf, "simulate", str(out / "out.mcap"), "--seconds", "1"]
    return [*ratkf, "batch", str(log), str(log), "-o", str(out / "batch"), "--quiet",
            "--workers", "2"]  # fmt: skip


def _outputs(name: str, out: Path) -> list[Path]:
    """The MCAP outputs a successful ``name`` leaves in ``out``."""
    if name == "batch":
        return sorted((out / "batch").glob("*.mcap"))
    return [out / "out.mcap"]


def _leftovers(out: Path) -> list[str]:
    return sorted(str(p) for p in out.rglob("*") if ".partial" in p.name)


def _complete(path: Path) -> bool:
    if not is_complete_output(path):  # ratkf outputs; convert and simulate write plain MCAPs
        from mcap.reader import make_reader

        with path.open("rb") as f:
            return make_reader(f).get_summary() is not None
    return True


def signal_once(name: str, log: Path, out: Path, delay_s: float, sig: signal.Signals) -> str:
    """Start ``name``, send ``sig`` after ``delay_s``, check the invariants; the outcome."""
    out.mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        _command(name, log, out),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its own process group, like a shell job
    )
    time.sleep(delay_s)
    if proc.poll() is None:
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)  # Ctrl-C reaches every process of the job
        else:
            proc.send_signal(sig)
    try:
        _, stderr = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise AssertionError(f"{name} did not stop within 120 s of {sig.name}") from None
    where = f"{name} {sig.name} after {delay_s:.3f} s: exit {proc.returncode}"
    if proc.returncode == 1 and "init_import_site" in stderr:
        # SIGINT while the interpreter imports site, before any of ratkf: CPython's own
        # "Fatal Python error" (nothing ratkf can catch), and nothing written
        assert not any(out.rglob("*")), f"{where}: files written before ratkf started"
        return "killed_at_startup"
    assert "Traceback" not in stderr, f"{where}\n{stderr}"
    # -2/-15: killed by the signal itself, before the interpreter ran any ratkf code or
    # while it shuts down after the command (the shell shows 130/143 too)
    assert proc.returncode in (0, 130, 143, -signal.SIGINT, -signal.SIGTERM), f"{where}\n{stderr}"
    assert not _leftovers(out), f"{where}: left {_leftovers(out)}\n{stderr}"
    outputs = _outputs(name, out)
    present = [p for p in outputs if p.exists()]
    assert all(_complete(p) for p in present), f"{where}: incomplete {present}"
    if proc.returncode == 0:
        assert present and len(present) == len(outputs), f"{where}: no output\n{stderr}"
        return "completed"
    if proc.returncode > 0:
        assert stderr.strip().splitlines()[-1].startswith("Error: interrupted"), f"{where}"
    return "interrupted"


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1-s simulated log (10 images), so one command runs in a second or two."""
    log = tmp_path_factory.mktemp("stress") / "small.mcap"
    subprocess.run(
        [sys.executable, "-m", "ratkf_cli", "simulate", str(log), "--seconds", "1"],
        check=True,
        capture_output=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    return log


def _duration(name: str, log: Path, out: Path) -> float:
    """Wall time of an unsignalled ``name``."""
    out.mkdir()
    started = time.perf_counter()
    subprocess.run(
        _command(name, log, out),
        check=True,
        capture_output=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    return time.perf_counter() - started


def stress(name: str, log: Path, tmp: Path, count: int, seed: int) -> dict[str, Any]:
    """Signal ``name`` at ``count`` random moments of its whole life (up to 1.1 times an
    unsignalled run, measured every 10 signals): outcome counts and the failures."""
    rng = random.Random(seed)
    outcomes: dict[str, Any] = {
        "clean_s": [],
        "completed": 0,
        "interrupted": 0,
        "killed_at_startup": 0,
    }
    failures: list[str] = []
    for i in range(count):
        if i % 10 == 0:  # the load of a shared machine changes: measure again
            total = _duration(name, log, tmp / f"clean{i}")
            outcomes["clean_s"].append(round(total, 1))
        delay = rng.uniform(0.0, 1.1 * total)
        sig = rng.choice((signal.SIGINT, signal.SIGTERM))
        try:
            outcomes[signal_once(name, log, tmp / f"try{i}", delay, sig)] += 1
        except AssertionError as err:
            failures.append(str(err))
            print(f"\nFAILED {err}", flush=True)
        if (i + 1) % 20 == 0:
            print(f"\n{name}: {i + 1}/{count} {outcomes} {len(failures)} failed", flush=True)
    outcomes["failures"] = failures
    return outcomes


@pytest.mark.parametrize("name", ["run", "batch"])
def test_signals_at_a_few_moments_leave_no_partial(
    name: str, small_log: Path, tmp_path: Path
) -> None:
    """Mid-way (Ctrl-C to the job) and near the end (finishing the output; ``kill``)."""
    total = _duration(name, small_log, tmp_path / "clean")
    for i, (fraction, sig) in enumerate([(0.5, signal.SIGINT), (0.9, signal.SIGTERM)]):
        signal_once(name, small_log, tmp_path / f"try{i}", fraction * total, sig)


@pytest.mark.skipif(FULL_COUNT <= 0, reason="slow: set RATKF_STRESS_COUNT=200 to run it")
@pytest.mark.parametrize("name", COMMANDS)
def test_signals_at_random_moments_leave_no_partial(
    name: str, small_log: Path, tmp_path: Path
) -> None:
    outcomes = stress(name, small_log, tmp_path, FULL_COUNT, seed=23)
    failures = outcomes.pop("failures")
    print(f"\n{name}: {FULL_COUNT} signals: {outcomes}, {len(failures)} failed")
    assert not failures, "\n\n".join(failures[:5])
