"""Paths that cannot be read or written: one ``Error:`` line, exit 1, no output file."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main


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


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_input(sample_log: Path, tmp_path: Path) -> None:
    log = tmp_path / "secret.mcap"
    shutil.copy(sample_log, log)
    log.chmod(0)
    code, lines = _run(str(log), "-o", str(tmp_path / "o.mcap"))
    assert code == 1 and lines == [f"Error: {log}: cannot read: Permission denied"]
