"""Seeded fuzz cases: every one ends with exit 0 or 1 and no traceback.

120 cases in the default run; the 500 of the full run are marked ``slow``
(``RATKF_SLOW_TESTS=1``), and ``benchmarks/fuzz.py`` runs thousands.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from .fuzzing import MUTATIONS, fuzz, simulate_sources


@pytest.fixture(scope="module")
def tiny_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return simulate_sources(tmp_path_factory.mktemp("fuzz_src"))


@pytest.mark.parametrize(
    "cases", [pytest.param(120, id="120"), pytest.param(500, id="500", marks=pytest.mark.slow)]
)
def test_fuzzed_logs_never_crash(tiny_logs: list[Path], cases: int) -> None:
    report = fuzz(tiny_logs, cases=cases, seed=20261214)
    assert report.cases == cases
    assert report.failures == [], "\n".join(report.failures[:10])
    # the cases are not all rejected at the door: some runs still succeed
    assert report.exit_codes[0] > 0 and report.exit_codes[1] > 0
    # every mutation, source log and command had its cases
    assert set(report.mutations) == set(MUTATIONS)
    assert set(report.sources) == {p.name for p in tiny_logs}
    assert set(report.commands) == {"info", "convert", "run"}
