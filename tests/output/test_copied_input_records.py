"""``ratkf run`` copies the input's MCAP metadata records and attachments into its output,
except an input record named ``"ratkf"`` (skipped and counted: the output holds exactly
one, this run's)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from ratkf_cli.cli import main
from ratkf_cli.errors import LogWriteError
from ratkf_cli.output.writer import METADATA_NAME, OutputWriter
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate

Records = tuple[list[Any], list[Any]]

METADATA = [
    ("calibration", {"camera": "left", "fx": "480.0"}),
    ("ratkf", {"config": '{"from": "an earlier run"}', "input": "old.bag"}),
    ("empty", {}),
]
ATTACHMENTS = [
    ("calib.yaml", "text/yaml", 1_700_000_000_000_000_001, 1_600_000_000_000_000_002, b"fx: 1\n"),
    ("blob.bin", "", 2**63 + 7, 0, bytes(range(256)) * 3),
]


@pytest.fixture(scope="module")
def extras_log(
    tmp_path_factory: pytest.TempPathFactory, mcap_with_extras: Callable[..., Path]
) -> Path:
    root = tmp_path_factory.mktemp("records")
    plain = root / "plain.mcap"
    simulate(SimulateConfig(out=plain, scenario=CorridorScenario(seconds=2.0, fps=10.0)))
    return mcap_with_extras(plain, root / "in.mcap", METADATA, ATTACHMENTS)


def _run(src: Path, out: Path, *args: str) -> dict[str, Any]:
    result = CliRunner().invoke(
        main, ["run", str(src), "-o", str(out), "--max-features", "60", "--json", *args]
    )
    assert result.exit_code == 0, result.output
    summary: dict[str, Any] = json.loads(result.output)
    return summary


def _own(metadata: list[Any]) -> dict[str, str]:
    """The output's one "ratkf" record."""
    (record,) = [m for name, m in metadata if name == METADATA_NAME]
    assert isinstance(record, dict)
    return record


def test_run_copies_records_and_skips_the_inputs_ratkf_record(
    extras_log: Path, tmp_path: Path, read_mcap_records: Callable[[Path], Records]
) -> None:
    metadata, attachments = read_mcap_records(extras_log)
    assert [n for n, _m in metadata].count(METADATA_NAME) == 1
    out = tmp_path / "out.mcap"
    summary = _run(extras_log, out)
    got_metadata, got_attachments = read_mcap_records(out)
    assert got_metadata[0][0] == METADATA_NAME and _own(got_metadata)["input"] == str(extras_log)
    assert got_metadata[1:] == [(n, m) for n, m in metadata if n != METADATA_NAME]
    assert got_attachments == attachments == ATTACHMENTS
    assert summary["skipped"]["not_copied_ratkf_metadata"] == 1
    assert "'ratkf'" in summary["first_skip"]["not_copied_ratkf_metadata"]
    assert (summary["metadata_copied"], summary["attachments_copied"]) == (len(metadata) - 1, 2)
    assert summary["messages_copied"] > 0 and summary["images_processed"] > 0

    # an earlier ratkf output as input: its "ratkf" record is this kind of clash
    again = tmp_path / "again.mcap"
    summary = _run(out, again)
    metadata_again, attachments_again = read_mcap_records(again)
    assert _own(metadata_again)["input"] == str(out)
    assert metadata_again[1:] == got_metadata[1:] and attachments_again == ATTACHMENTS
    assert summary["skipped"]["not_copied_ratkf_metadata"] == 1
    assert summary["skipped"]["not_copied_ratkf_topic"] > 0


def test_text_summary_counts_the_records(extras_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    result = CliRunner().invoke(
        main, ["run", str(extras_log), "-o", str(out), "--max-features", "60"]
    )
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert "input records copied: 3 metadata, 2 attachments" in lines
    assert any(line.startswith("  not_copied_ratkf_metadata: 1 (first: ") for line in lines)


def test_no_copy_input_copies_no_records(
    extras_log: Path, tmp_path: Path, read_mcap_records: Callable[[Path], Records]
) -> None:
    out = tmp_path / "out.mcap"
    summary = _run(extras_log, out, "--no-copy-input")
    metadata, attachments = read_mcap_records(out)
    assert [n for n, _m in metadata] == [METADATA_NAME] and attachments == []
    assert (summary["metadata_copied"], summary["attachments_copied"]) == (0, 0)
    assert "not_copied_ratkf_metadata" not in summary["skipped"]


def test_writer_copies_records_as_stored_and_refuses_its_own_name(tmp_path: Path) -> None:
    out = tmp_path / "w.mcap"
    with OutputWriter(out, metadata={"input": "x"}) as writer:
        writer.copy_metadata("calibration", {"fx": "1"})
        writer.copy_attachment("a.bin", "application/x", b"\x00\xff", 5, 2**64 - 1)
        with pytest.raises(LogWriteError, match="'ratkf' would clash"):
            writer.copy_metadata(METADATA_NAME, {"input": "y"})
        with pytest.raises(LogWriteError, match="create_time -1 ns out of range"):
            writer.copy_attachment("b.bin", "", b"", 0, -1)
    with out.open("rb") as f:
        reader = make_reader(f)
        assert [(m.name, m.metadata) for m in reader.iter_metadata()] == [
            (METADATA_NAME, {"input": "x"}),
            ("calibration", {"fx": "1"}),
        ]
        assert [
            (a.name, a.media_type, a.data, a.log_time, a.create_time)
            for a in reader.iter_attachments()
        ] == [("a.bin", "application/x", b"\x00\xff", 5, 2**64 - 1)]
