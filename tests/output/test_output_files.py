"""File handling of the output: never a half-written OUT, errors name the path."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from output_helpers import make_frame

from ratkf_cli.errors import LogWriteError
from ratkf_cli.output import OutputWriter, output_typestore, schema_text


def leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


def test_existing_output_is_refused_and_unchanged(tmp_path: Path) -> None:
    path = tmp_path / "out.mcap"
    path.write_bytes(b"keep me")
    with pytest.raises(LogWriteError) as info:
        OutputWriter(path, metadata={})
    assert str(info.value) == f"{path}: output exists (use --force to overwrite)"
    assert path.read_bytes() == b"keep me"
    assert leftovers(tmp_path) == ["out.mcap"]


def test_force_replaces_only_at_close(tmp_path: Path, rng: np.random.Generator) -> None:
    path = tmp_path / "out.mcap"
    path.write_bytes(b"old")
    writer = OutputWriter(path, metadata={"k": "v"}, force=True)
    writer.write_frame(make_frame(rng))
    assert path.read_bytes() == b"old"
    assert writer.partial_path == tmp_path / "out.mcap.partial"
    assert writer.partial_path.exists()
    writer.close()
    writer.close()  # idempotent
    assert leftovers(tmp_path) == ["out.mcap"]
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count > 0


def test_abort_leaves_nothing(tmp_path: Path, rng: np.random.Generator) -> None:
    path = tmp_path / "out.mcap"
    writer = OutputWriter(path, metadata={})
    writer.write_frame(make_frame(rng))
    writer.abort()
    writer.abort()  # idempotent
    assert leftovers(tmp_path) == []
    with pytest.raises(RuntimeError, match="closed"):
        writer.write_frame(make_frame(rng))


def test_abort_keeps_an_existing_output(tmp_path: Path) -> None:
    path = tmp_path / "out.mcap"
    path.write_bytes(b"old")
    OutputWriter(path, metadata={}, force=True).abort()
    assert path.read_bytes() == b"old"
    assert leftovers(tmp_path) == ["out.mcap"]


def test_exception_in_context_aborts(tmp_path: Path, rng: np.random.Generator) -> None:
    path = tmp_path / "out.mcap"
    with pytest.raises(KeyError), OutputWriter(path, metadata={}) as writer:
        writer.write_frame(make_frame(rng))
        raise KeyError("boom")
    assert leftovers(tmp_path) == []


def test_missing_directory(tmp_path: Path) -> None:
    path = tmp_path / "missing" / "out.mcap"
    with pytest.raises(LogWriteError) as info:
        OutputWriter(path, metadata={})
    assert str(info.value) == (
        f"{path}: output directory {str(tmp_path / 'missing')!r} does not exist"
    )
    assert leftovers(tmp_path) == []


def test_output_is_a_directory(tmp_path: Path) -> None:
    (tmp_path / "out.mcap").mkdir()
    with pytest.raises(LogWriteError, match="output is a directory"):
        OutputWriter(tmp_path / "out.mcap", metadata={}, force=True)


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_unwritable_directory(tmp_path: Path) -> None:
    directory = tmp_path / "ro"
    directory.mkdir()
    directory.chmod(0o555)
    try:
        with pytest.raises(LogWriteError, match=r"cannot create 'out.mcap.partial'"):
            OutputWriter(directory / "out.mcap", metadata={})
    finally:
        directory.chmod(0o755)
    assert leftovers(directory) == []


def full_disk_partial(tmp_path: Path) -> Path:
    """``tmp_path/out.mcap``, whose partial file is a link to ``/dev/full``."""
    if not os.access("/dev/full", os.W_OK):
        pytest.skip("/dev/full is not writable here")
    path = tmp_path / "out.mcap"
    (tmp_path / "out.mcap.partial").symlink_to("/dev/full")
    return path


def test_full_disk_at_close(tmp_path: Path, rng: np.random.Generator) -> None:
    path = full_disk_partial(tmp_path)
    writer = OutputWriter(path, metadata={})
    writer.write_frame(make_frame(rng))  # buffered in the open chunk
    with pytest.raises(LogWriteError) as info:
        writer.close()
    assert str(info.value) == f"{path}: write failed (finishing): No space left on device"
    assert leftovers(tmp_path) == []


def test_full_disk_while_copying(tmp_path: Path, rng: np.random.Generator) -> None:
    path = full_disk_partial(tmp_path)
    store = output_typestore()
    types = store.types
    side = 1024  # 1 MiB of incompressible pixels: zstd cannot shrink it below the buffer
    image = types["sensor_msgs/msg/Image"](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="cam"
        ),
        height=side,
        width=side,
        encoding="mono8",
        is_bigendian=0,
        step=side,
        data=rng.integers(0, 256, size=side * side, dtype=np.uint8),
    )
    data = bytes(store.serialize_cdr(image, "sensor_msgs/msg/Image"))
    text = schema_text(store, "sensor_msgs/msg/Image")
    with pytest.raises(LogWriteError) as info, OutputWriter(path, metadata={}) as writer:
        for i in range(8):  # more than a chunk: the writer must hit the disk
            writer.copy_message("/camera/image_raw", "sensor_msgs/msg/Image", text, data, i)
    assert str(info.value) == (f"{path}: write failed (/camera/image_raw): No space left on device")
    assert leftovers(tmp_path) == []


def test_metadata_must_be_strings(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="metadata must map str to str"):
        OutputWriter(tmp_path / "out.mcap", metadata={"seed": 3})  # type: ignore[dict-item]
    assert leftovers(tmp_path) == []


def test_bad_method_name_is_a_programming_error(tmp_path: Path, rng: np.random.Generator) -> None:
    with OutputWriter(tmp_path / "out.mcap", metadata={}) as writer:
        with pytest.raises(ValueError, match="cannot name an output topic"):
            writer.write_frame(make_frame(rng, methods=("a/b",)))
        with pytest.raises(ValueError, match="repeated method names"):
            writer.write_frame(make_frame(rng, methods=("ekf", "ekf")))
