"""Shared fixtures: paths to the bundled sample and to the external logs."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_logs" / "corridor.mcap"
EXTERNAL = ROOT.parent / "shared" / "external_logs"


@pytest.fixture(scope="session")
def external_logs() -> Path:
    """The folder of real logs written by other tools (skips when absent)."""
    if not EXTERNAL.is_dir():
        pytest.skip(f"external logs folder {EXTERNAL} is absent")
    return EXTERNAL


@pytest.fixture(scope="session")
def sample_log() -> Path:
    """The bundled corridor sample."""
    if not SAMPLE.exists():
        pytest.fail(f"bundled sample {SAMPLE} is missing: run sample_logs/make_samples.py")
    return SAMPLE
