"""ratkf_cli.atomic: the one partial-file-then-rename write every output uses."""

from __future__ import annotations

from pathlib import Path

import pytest

from ratkf_cli import atomic, partials


def test_write_atomic_replaces_the_file_and_leaves_no_partial(tmp_path: Path) -> None:
    path = tmp_path / "out.json"
    path.write_text("old", encoding="utf-8")
    atomic.write_atomic(path, "new ✓\n")
    assert path.read_bytes() == "new ✓\n".encode()
    atomic.write_atomic(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    assert partials.remove_all() == []  # nothing left tracked


def test_the_partial_is_tracked_until_commit(tmp_path: Path) -> None:
    target = atomic.AtomicFile(tmp_path / "out.bin")
    assert target.partial == tmp_path / "out.bin.partial"
    stream = target.open()
    stream.write(b"data")
    assert not target.path.exists()
    assert target.commit()
    assert target.path.read_bytes() == b"data"
    assert not target.partial.exists()
    assert partials.remove_all() == []


def test_an_interrupt_removes_the_tracked_partial(tmp_path: Path) -> None:
    target = atomic.AtomicFile(tmp_path / "out.bin")
    target.open().write(b"half")
    assert partials.remove_all() == [target.partial]  # what the signal handler does
    assert not target.partial.exists()
    assert target.discard() is None  # already gone: harmless
    assert not target.path.exists()


def test_commit_without_overwrite_keeps_an_existing_file(tmp_path: Path) -> None:
    path = tmp_path / "out.bin"
    target = atomic.AtomicFile(path)
    target.open().write(b"new")
    path.write_bytes(b"appeared meanwhile")
    assert not target.commit(overwrite=False)
    assert path.read_bytes() == b"appeared meanwhile"
    assert target.discard() is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]
    assert partials.remove_all() == []


def test_a_failed_write_leaves_neither_file(tmp_path: Path) -> None:
    path = tmp_path / "missing" / "out.json"  # no such folder
    with pytest.raises(OSError):
        atomic.write_atomic(path, "x")
    assert not path.parent.exists()
    assert partials.remove_all() == []


def test_sync_path_syncs_a_bag_directory(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    (bag / "sub").mkdir(parents=True)
    (bag / "metadata.yaml").write_text("x", encoding="utf-8")
    (bag / "sub" / "data.db3").write_bytes(b"y")
    atomic.sync_path(bag)
    atomic.sync_path(bag / "metadata.yaml")
    atomic.fsync_directory(tmp_path / "nowhere")  # best effort: no error
