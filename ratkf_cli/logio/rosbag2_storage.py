"""The storage files of a rosbag2 directory, from its ``metadata.yaml`` or, without one,
from the files lying in it (a recorder that was stopped before it wrote the file).

rosbags reads the directory itself; these helpers find the ``.mcap`` files it does not
expose: for their metadata records and attachments, and for ``--on-corrupt skip``, which
reads a damaged MCAP storage file in recovery mode.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.backend import is_damaged_input_error

__all__ = ["Rosbag2Storage", "missing_metadata_hint", "read_storage", "recoverable_mcap"]


@dataclass(frozen=True, slots=True)
class Rosbag2Storage:
    """What ``metadata.yaml`` says of a rosbag2 directory's storage.

    Attributes:
        identifier: ``storage_identifier`` (``mcap``, ``sqlite3``, …).
        files: the storage files, in the order listed, resolved inside the directory by
            name (as rosbag2 and rosbags do).
    """

    identifier: str
    files: tuple[Path, ...]


def read_storage(directory: Path) -> Rosbag2Storage:
    """Parse ``directory/metadata.yaml``.

    Raises:
        LogReadError: the file is missing or does not parse as rosbag2 metadata.
    """
    from ruamel.yaml import YAML, YAMLError

    try:
        info = YAML(typ="safe").load((directory / "metadata.yaml").read_text())
        bag = info["rosbag2_bagfile_information"]
        identifier = str(bag.get("storage_identifier") or "")
        names = [Path(str(rel)).name for rel in bag.get("relative_file_paths") or []]
    except Exception as err:
        # not YAML, or YAML of another shape (a list, a string, no such key)
        shape = isinstance(err, (YAMLError, TypeError, AttributeError))
        if not shape and not is_damaged_input_error(err):
            raise
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise LogReadError(f"{directory}: cannot read metadata.yaml: {reason}") from err
    return Rosbag2Storage(identifier, tuple(directory / name for name in names))


def recoverable_mcap(directory: Path) -> Path | None:
    """The one MCAP storage file of a rosbag2 directory, to read in recovery mode.

    From ``metadata.yaml`` when it reads; otherwise (missing or broken: the recorder did
    not finish) the ``*.mcap`` files in the directory.

    Returns:
        The file, or ``None`` when the storage is not MCAP (sqlite3, or a compressed
        ``.mcap.zstd`` file, which has no recovery mode).

    Raises:
        LogReadError: several MCAP storage files (each can be read on its own).
    """
    try:
        storage = read_storage(directory)
    except LogReadError:
        files = tuple(sorted(directory.glob("*.mcap")))
    else:
        if storage.identifier != "mcap" or not all(f.suffix == ".mcap" for f in storage.files):
            return None
        files = storage.files
    if len(files) > 1:
        raise LogReadError(
            f"{directory}: --on-corrupt skip reads one MCAP storage file at a time; this "
            f"bag has {len(files)} ({', '.join(f.name for f in files)}): give each file"
        )
    return files[0] if files else None


def missing_metadata_hint(directory: Path) -> str:
    """What to do about a directory without ``metadata.yaml``, from the files in it ("" when
    it holds no storage file)."""
    if any(directory.glob("*.mcap")):
        return (
            " (its MCAP storage file can be read: ratkf run, convert and info take "
            "--on-corrupt skip)"
        )
    if any(directory.glob("*.db3")):
        return " (ros2 bag reindex writes it)"
    return ""
