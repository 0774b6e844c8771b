"""Low frame rates (issue 22, Done-when 3): images dropped from the 10 Hz sample, poses
kept; descriptor tracks keep the landmarks accurate at 1 and 2 Hz, and at 10 Hz ``auto``
is KLT (the same landmarks, so the same accuracy and cost)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap.writer import Writer

from ratkf_cli.cli import main
from ratkf_cli.evaluation.output_log import read_run_output
from ratkf_cli.simulate.truth import default_truth_path


def keep_every(src: Path, dst: Path, every: int) -> int:
    """Copy ``src`` keeping one image in ``every`` (every other message kept); images kept."""
    kept = 0
    with src.open("rb") as f, dst.open("wb") as g:
        reader, writer = make_reader(f), Writer(g)
        writer.start(profile="ros2", library="test_low_rate")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        n = 0
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            assert schema is not None
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            if schema.name.endswith("CompressedImage"):
                n += 1
                if (n - 1) % every:
                    continue
                kept += 1
            writer.add_message(
                channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence
            )
        writer.finish()
    return kept


def _run_and_eval(log: Path, out: Path, truth: Path, *extra: str) -> tuple[dict, dict]:
    args = ["run", str(log), "-o", str(out), "--no-copy-input", "--force", *extra]
    result = CliRunner().invoke(main, [*args, "--json", "--eval-truth", str(truth)])
    assert result.exit_code == 0, result.output
    doc: dict[str, Any] = json.loads(result.output)
    (method,) = [m for m in doc["eval"]["methods"] if m["method"] == "rational"]
    return doc, method


@pytest.mark.parametrize(("every", "hz"), [(5, 2), (10, 1)])
def test_descriptor_tracks_at_low_frame_rates(
    sample_log: Path, tmp_path: Path, every: int, hz: int
) -> None:
    log = tmp_path / f"corridor_{hz}hz.mcap"
    assert keep_every(sample_log, log, every) == 100 // every
    truth = default_truth_path(sample_log)
    doc, orb = _run_and_eval(log, tmp_path / "auto.mcap", truth, "--init-depth", "10")
    assert doc["tracker"] == "orb" and f"{hz} Hz" in doc["tracker_reason"]
    # scored: landmarks seen in 4+ images (the eval default of 6 would leave few at 1 Hz)
    result = CliRunner().invoke(
        main,
        [
            "eval",
            str(tmp_path / "auto.mcap"),
            "--truth",
            str(truth),
            "--json",
            "--min-sightings",
            "4",
        ],
    )
    assert result.exit_code == 0, result.output
    (m,) = [x for x in json.loads(result.output)["methods"] if x["method"] == "rational"]
    assert m["scored"] >= 20
    assert m["median_rel_error"] <= 0.05
    _, klt = _run_and_eval(
        log, tmp_path / "klt.mcap", truth, "--init-depth", "10", "--tracker", "klt"
    )
    assert orb["scored"] > klt["scored"]  # KLT loses its tracks between distant images


def test_auto_at_10_hz_is_klt(short_sample_log: Path, tmp_path: Path) -> None:
    log, truth = short_sample_log, default_truth_path(short_sample_log)
    auto_doc, auto = _run_and_eval(log, tmp_path / "auto.mcap", truth)
    klt_doc, klt = _run_and_eval(log, tmp_path / "klt.mcap", truth, "--tracker", "klt")
    assert auto_doc["tracker"] == klt_doc["tracker"] == "klt"
    assert "10 Hz" in auto_doc["tracker_reason"] and klt_doc["tracker_reason"] == ""
    a = read_run_output(tmp_path / "auto.mcap").methods["rational"].final_map
    b = read_run_output(tmp_path / "klt.mcap").methods["rational"].final_map
    assert np.array_equal(a.ids, b.ids) and np.array_equal(a.positions_xyz, b.positions_xyz)
    assert auto["median_rel_error"] == klt["median_rel_error"]
