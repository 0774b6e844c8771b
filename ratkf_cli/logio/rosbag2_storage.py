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

__all__ = ["Rosbag2Storage", "missing_metadata_hint", "read_storage", "recoverable_mcaps"]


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


def recoverable_mcaps(directory: Path) -> tuple[Path, ...]:
    """The MCAP storage files of a rosbag2 directory, to read in recovery mode.

    From ``metadata.yaml`` when it reads; otherwise (missing or broken: the recorder did
    not finish) the ``*.mcap`` files in the directory, by name.

    Returns:
        The files, or none when the storage is not MCAP (sqlite3, or compressed
        ``.mcap.zstd`` files, which have no recovery mode).
    """
    try:
        storage = read_storage(directory)
    except LogReadError:
        return tuple(sorted(directory.glob("*.mcap")))
    if storage.identifier != "mcap" or not all(f.suffix == ".mcap" for f in storage.files):
        return ()
    return storage.files


def missing_metadata_hint(directory: Path) -> str:
    """What to do about a directory without ``metadata.yaml``, from the files in it ("" when
    it holds no storage file)."""
    if any(directory.glob("*.mcap")):
        return (
            " (its MCAP storage files can be read: ratkf run, convert and info take "
            "--on-corrupt skip)"
        )
    if any(directory.glob("*.db3")):
        return " (ros2 bag reindex writes it)"
    return ""
