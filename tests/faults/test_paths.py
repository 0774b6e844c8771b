"""Paths that cannot be read or written: one ``Error:`` line, exit 1, no output file."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main
from ratkf_cli.errors import LogWriteError
from ratkf_cli.estimation.records import STATUS_LOST, LandmarkTable
from ratkf_cli.output.publication import MethodPublication


def _run(*args: str) -> tuple[int, list[str]]:
    result = CliRunner().invoke(main, ["run", *args, "-q", "--max-features", "50"])
    assert "Traceback" not in result.output
    return result.exit_code, result.output.strip().splitlines()


@contextlib.contextmanager
def _tmpfs(path: Path, options: str) -> Iterator[Path]:
    """A small tmpfs mounted at ``path`` (needs root and mount rights; else skip)."""
    path.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root to mount a small or read-only tmpfs")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount tmpfs here: {done.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=False)


def test_output_in_a_missing_directory(sample_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "missing" / "o.mcap"
    code, lines = _run(str(sample_log), "-o", str(out))
    assert code == 1
    assert lines == [f"Error: {out}: output directory '{out.parent}' does not exist"]


def test_output_in_a_read_only_directory(sample_log: Path, tmp_path: Path) -> None:
    with _tmpfs(tmp_path / "ro", "ro,size=1m") as ro:
        out = ro / "o.mcap"
        code, lines = _run(str(sample_log), "-o", str(out))
        assert code == 1 and len(lines) == 1
        assert lines[0].startswith(f"Error: {out}: cannot create") and "Read-only" in lines[0]
        assert not out.exists()


def test_full_disk_leaves_no_output(sample_log: Path, tmp_path: Path) -> None:
    with _tmpfs(tmp_path / "small", "size=1m") as small:
        out = small / "o.mcap"
        code, lines = _run(str(sample_log), "-o", str(out))
        assert code == 1 and len(lines) == 1
        assert lines[0].startswith(f"Error: {out}: write failed")
        assert lines[0].endswith("No space left on device")
        assert list(small.iterdir()) == []


def _lost_landmarks(n: int) -> LandmarkTable:
    return LandmarkTable(
        ids=np.arange(n, dtype=np.uint64),
        positions_xyz=np.ones((n, 3)),
        covariances=np.tile(np.eye(3), (n, 1, 1)),
        status=np.full(n, STATUS_LOST, dtype=np.uint8),
        sightings=np.full(n, 6, dtype=np.uint32),
        updates=np.full(n, 5, dtype=np.uint32),
        first_stamp_ns=np.zeros(n, dtype=np.int64),
        first_uv=np.zeros((n, 2), dtype=np.float32),
        last_r=np.ones(n),
        nis=np.ones(n),
    )


def test_a_full_disk_under_the_retired_spool_is_the_outputs_write_error(tmp_path: Path) -> None:
    """The retired landmarks' spool lives on the output's disk: filling it is a write
    error of the output (one line, no traceback), and the spool then closes quietly."""
    with _tmpfs(tmp_path / "tiny", "size=64k") as tiny:
        out = tiny / "o.mcap"
        publication = MethodPublication(out)
        with pytest.raises(LogWriteError) as caught:
            publication.retire(_lost_landmarks(5_000))  # ~700 kB
        assert str(caught.value) == (
            f"{out}: write failed (retired landmarks' spool): No space left on device"
        )
        publication.close()
        publication.close()
        assert list(tiny.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_input(sample_log: Path, tmp_path: Path) -> None:
    log = tmp_path / "secret.mcap"
    shutil.copy(sample_log, log)
    log.chmod(0)
    code, lines = _run(str(log), "-o", str(tmp_path / "o.mcap"))
    assert code == 1 and lines == [f"Error: {log}: cannot read: Permission denied"]
