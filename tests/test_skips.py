"""Skip reasons are one enum whose values are the documented JSON keys (issue 19)."""

from __future__ import annotations

import json
from pathlib import Path

from ratkf_cli.skips import IMAGE_SKIP_REASONS, SkipReason, not_copied
from ratkf_cli.summary import RunSummary

FORMATS = (Path(__file__).resolve().parents[1] / "formats" / "README.md").read_text("utf-8")


def test_every_reason_is_documented_in_formats_readme() -> None:
    missing = [r.value for r in SkipReason if f"`{r.value}`" not in FORMATS]
    assert missing == []


def test_a_reason_is_its_json_key() -> None:
    summary = RunSummary("in.mcap", "out.mcap")
    summary.skip(SkipReason.POSE_GAP, "first")
    summary.skip(SkipReason.POSE_GAP, "second")
    summary.skip(SkipReason.BAD_IMAGE, "bad")
    assert f"{SkipReason.POSE_GAP}" == str(SkipReason.POSE_GAP) == "pose_gap"
    data = json.loads(json.dumps(summary.to_dict()))
    assert data["skipped"] == {"bad_image": 1, "pose_gap": 2}
    assert data["first_skip"] == {"bad_image": "bad", "pose_gap": "first"}
    assert all(type(key) is str for key in summary.skipped)
    assert "pose_gap" in IMAGE_SKIP_REASONS


def test_channels_not_copied_are_named_by_their_encoding() -> None:
    assert not_copied("protobuf") is SkipReason.NOT_COPIED_PROTOBUF
    assert not_copied("json") is SkipReason.NOT_COPIED_JSON
    assert not_copied("") is SkipReason.NOT_COPIED_UNKNOWN
    assert not_copied("x-custom") is SkipReason.NOT_COPIED_UNKNOWN
    assert not_copied("ratkf_topic") is SkipReason.NOT_COPIED_UNKNOWN
