"""500 seeded fuzz cases in CI: every one ends with exit 0 or 1 and no traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main

from .fuzzing import fuzz


@pytest.fixture(scope="module")
def tiny_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("fuzz_src")
    logs = []
    for name, fmt in (("tiny.mcap", "mcap"), ("tiny_db3", "db3"), ("tiny.bag", "bag")):
        out = root / name
        args = ["simulate", str(out), "--seconds", "1", "--format", fmt]
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 0, result.output
        logs.append(out)
    return logs


def test_fuzzed_logs_never_crash(tiny_logs: list[Path]) -> None:
    report = fuzz(tiny_logs, cases=500, seed=20261214)
    assert report.cases == 500
    assert report.failures == [], "\n".join(report.failures[:10])
    # the cases are not all rejected at the door: some runs still succeed
    assert report.exit_codes[0] > 0 and report.exit_codes[1] > 0
