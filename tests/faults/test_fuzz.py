"""500 seeded fuzz cases in CI: every one ends with exit 0 or 1 and no traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from .fuzzing import fuzz, simulate_sources


@pytest.fixture(scope="module")
def tiny_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return simulate_sources(tmp_path_factory.mktemp("fuzz_src"))


def test_fuzzed_logs_never_crash(tiny_logs: list[Path]) -> None:
    report = fuzz(tiny_logs, cases=500, seed=20261214)
    assert report.cases == 500
    assert report.failures == [], "\n".join(report.failures[:10])
    # the cases are not all rejected at the door: some runs still succeed
    assert report.exit_codes[0] > 0 and report.exit_codes[1] > 0
