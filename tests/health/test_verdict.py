"""The health verdict's thresholds, one finding at a time (issue 16)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import chi2

from ratkf_cli.estimation.records import FLAG_GATED, UpdateBatch
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.health import (
    CHI2_2_MEDIAN,
    CHI2_2_Q99,
    Health,
    MethodFacts,
    MethodStats,
    RunFacts,
    TrackStats,
    judge,
)

GOOD = MethodFacts(
    updates=10_000,
    rejected=10,
    nis_median=CHI2_2_MEDIAN,
    nis_tail=0.01,
    landmarks=500,
    bad_landmarks=0,
    low_parallax=0.1,
    common_shift_px=0.8,
    explained_shift_px=1.0,
)
RUN = RunFacts(images_total=100, images_processed=100, track_length_median=12.0)


def _codes(health: Health) -> dict[str, str]:
    return {f.code: f.level for f in health.findings}


def test_chi_square_constants_are_scipys() -> None:
    assert math.isclose(CHI2_2_MEDIAN, chi2.ppf(0.5, 2), rel_tol=1e-12)
    assert math.isclose(CHI2_2_Q99, chi2.ppf(0.99, 2), rel_tol=1e-12)


def test_a_consistent_run_is_ok() -> None:
    health = judge(GOOD, RUN)
    assert health.verdict == "ok" and health.findings == ()


@pytest.mark.parametrize(
    ("change", "code", "level", "flag"),
    [
        ({"rejected": 600}, "rejected_updates", "warn", "--extrinsics"),
        ({"rejected": 5000}, "rejected_updates", "bad", "--pose-sigma"),
        ({"nis_median": 5.0}, "nis_high", "warn", "--pixel-sigma"),
        ({"nis_median": 20.0}, "nis_high", "bad", "--pose-sigma"),
        ({"nis_median": 0.05}, "nis_low", "warn", "--pose-sigma"),
        ({"nis_tail": 0.08}, "nis_tail", "warn", "--pixel-sigma"),
        ({"nis_tail": 0.3}, "nis_tail", "bad", "--extrinsics"),
        ({"bad_landmarks": 10}, "diverged_landmarks", "warn", "--init-depth"),
        ({"bad_landmarks": 100}, "diverged_landmarks", "bad", "--init-depth"),
        ({"low_parallax": 0.7}, "low_parallax", "warn", "parallax"),
        ({"common_shift_px": 2.5}, "common_shift", "warn", "--pose-sigma"),
        ({"updates": 50, "rejected": 0}, "little_data", "warn", "--max-features"),
    ],
)
def test_each_finding_names_its_threshold_and_flag(
    change: dict[str, float], code: str, level: str, flag: str
) -> None:
    health = judge(dataclasses.replace(GOOD, **change), RUN)  # type: ignore[arg-type]
    assert _codes(health) == {code: level}
    assert health.verdict == level
    (finding,) = health.findings
    assert flag in finding.message
    assert finding.value > finding.threshold or code in ("nis_low", "little_data")


def test_run_level_findings() -> None:
    short = dataclasses.replace(RUN, track_length_median=2.0)
    assert _codes(judge(GOOD, short)) == {"short_tracks": "warn"}
    tiny_log = dataclasses.replace(short, images_total=5, images_processed=5)
    assert _codes(judge(GOOD, tiny_log)) == {}  # the log is short, not the tracks
    skipped = dataclasses.replace(
        RUN, images_processed=90, image_skips={"pose_gap": 8, "before_camera_info": 2}
    )
    health = judge(GOOD, skipped)
    assert _codes(health) == {"images_skipped": "warn"}
    assert "8 pose_gap (--max-pose-gap)" in health.findings[0].message
    most = dataclasses.replace(RUN, images_processed=40)
    assert _codes(judge(GOOD, most)) == {"images_skipped": "bad"}


def test_common_shift_floor_scales_with_the_pixel_noise() -> None:
    facts = dataclasses.replace(GOOD, common_shift_px=0.4, explained_shift_px=0.0)
    assert _codes(judge(facts, RUN)) == {}  # below half of sigma_px = 1
    tight = dataclasses.replace(RUN, pixel_sigma_px=0.5)
    assert _codes(judge(facts, tight)) == {"common_shift": "warn"}


def test_health_round_trips_through_its_dict() -> None:
    health = judge(dataclasses.replace(GOOD, rejected=5000, nis_median=20.0), RUN)
    assert Health.from_dict(health.to_dict()) == health


def _pose(cov: np.ndarray | None) -> CameraPose:
    return CameraPose(0, np.eye(3), np.zeros(3), cov, np.zeros(3))


def _batch(nis: np.ndarray, innovation: np.ndarray, gated: np.ndarray) -> UpdateBatch:
    m = nis.size
    return UpdateBatch(
        landmark_ids=np.arange(m, dtype=np.uint64),
        innovation=innovation,
        nis=nis,
        r_dims=np.ones((m, 2)),
        r=np.where(gated, 0.0, 1.0),
        depth_before=np.full(m, 4.0),
        depth_after=np.full(m, 4.0),
        sigma_depth=np.full(m, 0.4),
        flags=np.where(gated, FLAG_GATED, 0).astype(np.uint8),
    )


def test_method_stats_measure_nis_rejections_and_a_common_shift() -> None:
    rng = np.random.default_rng(0)
    stats = MethodStats()
    shift = np.array([2.0, -1.0])
    for _ in range(50):
        nis = rng.chisquare(2, size=200)
        gated = np.zeros(200, dtype=bool)
        gated[:4] = True
        innovation = rng.standard_normal((200, 2)) + shift
        stats.add(_batch(nis, innovation, gated), _pose(None), 500.0)
    facts = stats.facts(landmarks=200, diverged=0)
    assert facts.updates == 50 * 196 and facts.rejected == 50 * 4
    assert facts.nis_median == pytest.approx(CHI2_2_MEDIAN, rel=0.05)
    assert facts.nis_tail == pytest.approx(0.01, abs=0.004)
    # RMS per axis of the common shift (2, -1): sqrt(5 / 2)
    assert facts.common_shift_px == pytest.approx(math.sqrt(2.5), rel=0.05)
    assert facts.explained_shift_px == 0.0
    assert facts.low_parallax == 0.0  # sigma 0.4 m at 4 m


def test_explained_shift_of_a_rotation_noise_is_f_sigma() -> None:
    stats = MethodStats()
    sigma = math.radians(0.2)
    cov = np.diag([0.0, 0.0, 0.0, sigma**2, sigma**2, sigma**2])
    rng = np.random.default_rng(1)
    for _ in range(20):
        batch = _batch(rng.chisquare(2, 50), rng.standard_normal((50, 2)), np.zeros(50, bool))
        stats.add(batch, _pose(cov), 500.0)
    assert stats.facts(50, 0).explained_shift_px == pytest.approx(500.0 * sigma, rel=1e-9)


def test_track_stats_median_length() -> None:
    tracks = TrackStats()
    for k in range(5):
        tracks.add(np.arange(k, 3 + k, dtype=np.uint64))
    # ids 0..6 seen 1, 2, 3, 3, 3, 2, 1 times
    assert tracks.median_length() == 2.0
    assert math.isnan(TrackStats().median_length())
