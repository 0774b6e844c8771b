"""Fixtures of the simulator tests: small logs written once per session with the real writers."""

from __future__ import annotations

import pytest
from simulate_helpers import SimLog, make_log


@pytest.fixture(scope="session")
def short_log(tmp_path_factory: pytest.TempPathFactory) -> SimLog:
    """2 s at 10 fps (20 JPEG images, 100 odometry), bare MCAP."""
    return make_log(tmp_path_factory.mktemp("short"), "short.mcap", seconds=2.0, fps=10.0, seed=7)


@pytest.fixture(scope="session")
def long_log(tmp_path_factory: pytest.TempPathFactory) -> SimLog:
    """14 s at 2 fps (28 images, 700 odometry messages): odometry statistics."""
    return make_log(tmp_path_factory.mktemp("long"), "long.mcap", seconds=14.0, fps=2.0, seed=3)


@pytest.fixture(scope="session")
def raw_log(tmp_path_factory: pytest.TempPathFactory) -> SimLog:
    """0.5 s, raw mono8 images."""
    return make_log(
        tmp_path_factory.mktemp("raw"), "raw.mcap", seconds=0.5, fps=10.0, seed=7, raw_images=True
    )
