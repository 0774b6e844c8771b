"""Bad input on the run path: one ``Error:`` line, exit 1 for data, 2 for usage."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap.writer import Writer

from ratkf_cli.cli import main


def _invoke(*args: str) -> tuple[int, list[str]]:
    result = CliRunner().invoke(main, list(args))
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result.exit_code, result.output.strip().splitlines()


def _one_error(lines: list[str]) -> str:
    errors = [line for line in lines if line.startswith("Error:")]
    assert len(errors) == 1, lines
    return errors[0]


def test_missing_file(tmp_path: Path) -> None:
    code, lines = _invoke("run", str(tmp_path / "nope.mcap"), "-o", str(tmp_path / "o.mcap"))
    assert code == 1 and lines == [f"Error: {tmp_path / 'nope.mcap'}: no such file or directory"]


def test_empty_file(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    code, lines = _invoke("run", str(empty), "-o", str(tmp_path / "o.mcap"))
    assert code == 1 and lines == [f"Error: {empty}: empty file"]


def test_directory_that_is_not_a_bag(tmp_path: Path) -> None:
    d = tmp_path / "notabag"
    d.mkdir()
    code, lines = _invoke("run", str(d), "-o", str(tmp_path / "o.mcap"))
    assert code == 1 and lines == [f"Error: {d}: not a rosbag2 directory (no metadata.yaml)"]


def test_garbage_file(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not a log" * 100)
    code, lines = _invoke("run", str(junk), "-o", str(tmp_path / "o.mcap"))
    assert code == 1 and str(junk) in _one_error(lines)


def _copy_without(src: Path, dst: Path, drop_topic: str) -> None:
    """A real MCAP copy of ``src`` without one topic (mcap reader and writer)."""
    with src.open("rb") as f, dst.open("wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start(profile="ros2")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages():
            if channel.topic == drop_topic:
                continue
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[channel.schema_id]
                )
            writer.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time
            )
        writer.finish()


@pytest.mark.parametrize(
    ("topic", "message"),
    [
        ("/camera/camera_info", "no CameraInfo topic for camera /camera/image_raw/compressed"),
        ("/odom", "no pose topic in the log"),
        ("/camera/image_raw/compressed", "no camera image topic in the log"),
    ],
)
def test_log_missing_an_input(sample_log: Path, tmp_path: Path, topic: str, message: str) -> None:
    log = tmp_path / "partial_input.mcap"
    _copy_without(sample_log, log, topic)
    out = tmp_path / "o.mcap"
    code, lines = _invoke("run", str(log), "-o", str(out))
    assert code == 1 and message in _one_error(lines)
    assert not out.exists()


def test_existing_output_needs_force(sample_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "o.mcap"
    out.write_bytes(b"keep me")
    code, lines = _invoke("run", str(sample_log), "-o", str(out))
    assert code == 1 and "output exists" in _one_error(lines) and "--force" in lines[-1]
    assert out.read_bytes() == b"keep me"


def test_output_equal_to_input_is_refused(sample_log: Path) -> None:
    code, lines = _invoke("run", str(sample_log), "-o", str(sample_log), "--force")
    assert code == 1 and "would overwrite the input" in _one_error(lines)


@pytest.mark.parametrize(
    "flags",
    [
        ["--pixel-sigma", "-1"],
        ["--init-depth", "0"],
        ["--init-depth-sigma", "-0.5"],
        ["--max-features", "0"],
        ["--method", "kalman9000"],
        ["--map-every", "0"],
    ],
)
def test_nonsense_flag_values_are_usage_errors(
    sample_log: Path, tmp_path: Path, flags: list[str]
) -> None:
    code, lines = _invoke("run", str(sample_log), "-o", str(tmp_path / "o.mcap"), *flags)
    assert code == 2
    assert flags[0] in _one_error(lines)
    assert not (tmp_path / "o.mcap").exists()


def test_bad_extrinsics_is_one_error_line(sample_log: Path, tmp_path: Path) -> None:
    code, lines = _invoke(
        "run", str(sample_log), "-o", str(tmp_path / "o.mcap"), "--extrinsics", "1 2 3"
    )
    assert code == 1 and "--extrinsics must be 7" in _one_error(lines)
