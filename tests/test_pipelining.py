"""Decoding and tracking run ahead on threads of their own; the output must not depend on it."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from mcap.reader import make_reader

from ratkf_cli import pipeline
from ratkf_cli.config import RunConfig
from ratkf_cli.estimation import FilterParams
from ratkf_cli.logio import adapters
from ratkf_cli.tracking.klt import FeatureTracker, TrackFrame


def _config(log: Path, out: Path) -> RunConfig:
    return RunConfig(
        input_path=log,
        output_path=out,
        methods=("rational", "ekf"),
        filter=FilterParams(init_depth_m=10.0, init_depth_sigma_m=5.0),
        copy_input=False,
        force=True,
    )


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [
            (channel.topic, message.log_time, message.data)
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False)
        ]


def test_output_is_the_same_whatever_the_tracking_lookahead(
    short_sample_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    outputs = {}
    for ahead in (0, 1, 3):  # 0: track, then estimate, image by image
        monkeypatch.setattr(pipeline, "TRACK_AHEAD", ahead)
        out = tmp_path / f"ahead{ahead}.mcap"
        summary = pipeline.run(_config(short_sample_log, out))
        assert summary.images_processed == 30
        outputs[ahead] = _messages(out)
    assert len(outputs[0]) > 8 * 30  # 8 topics per image and 3 per map
    assert outputs[1] == outputs[0]
    assert outputs[3] == outputs[0]


def test_images_are_tracked_on_the_tracking_thread(
    sample_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    threads: set[str] = set()
    track = FeatureTracker.track

    def spy(self: FeatureTracker, gray: object, pose: object = None) -> TrackFrame:
        threads.add(threading.current_thread().name)
        return track(self, gray, pose)  # type: ignore[arg-type]

    decoders: set[str] = set()
    decode = adapters.gray_from_image

    def decode_spy(msg: object, *size: object) -> object:
        decoders.add(threading.current_thread().name)
        return decode(msg, *size)  # type: ignore[arg-type]

    monkeypatch.setattr(FeatureTracker, "track", spy)
    monkeypatch.setattr(adapters, "gray_from_image", decode_spy)
    pipeline.run(_config(sample_log, tmp_path / "out.mcap"))
    assert len(threads) == 1
    assert next(iter(threads)).startswith("ratkf-tracker")
    assert len(decoders) == 1
    assert next(iter(decoders)).startswith("ratkf-decoder")


def test_a_tracking_failure_stops_the_run_and_leaves_no_output(
    sample_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = []
    track = FeatureTracker.track

    def failing(self: FeatureTracker, gray: object, pose: object = None) -> TrackFrame:
        calls.append(1)
        if len(calls) == 5:
            raise RuntimeError("tracker bug")
        return track(self, gray, pose)  # type: ignore[arg-type]

    monkeypatch.setattr(FeatureTracker, "track", failing)
    with pytest.raises(RuntimeError, match="tracker bug"):
        pipeline.run(_config(sample_log, tmp_path / "out.mcap"))
    assert list(tmp_path.iterdir()) == []
    alive = [t.name for t in threading.enumerate() if t.name.startswith("ratkf-")]
    assert alive == []


def test_a_decoding_failure_stops_the_run_and_leaves_no_output(
    sample_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = []
    decode = adapters.gray_from_image

    def failing(msg: object, *size: object) -> object:
        calls.append(1)
        if len(calls) == 7:
            raise RuntimeError("decoder bug")
        return decode(msg, *size)  # type: ignore[arg-type]

    monkeypatch.setattr(adapters, "gray_from_image", failing)
    with pytest.raises(RuntimeError, match="decoder bug"):
        pipeline.run(_config(sample_log, tmp_path / "out.mcap"))
    assert list(tmp_path.iterdir()) == []
    alive = [t.name for t in threading.enumerate() if t.name.startswith("ratkf-")]
    assert alive == []
