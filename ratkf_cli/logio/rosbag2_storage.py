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
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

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
        files = tuple(sorted(directory.glob("*.mcap")))
        return files if _split_storage_names(files) else ()
    if storage.identifier != "mcap" or not all(f.suffix == ".mcap" for f in storage.files):
        return ()
    return storage.files


def _split_storage_names(files: tuple[Path, ...]) -> bool:
    """Whether ``files`` look like one bag's storage files: named as ``ros2 bag record``
    names them (one prefix, each ``PREFIX_<index>.mcap``: ``rosbag2_2024_..._0.mcap``),
    or one file named after its directory or written by a rosbag2 library (rosbag2,
    rosbags: the MCAP header's ``library``)."""
    if not files:
        return False
    prefixes = set()
    for f in files:
        prefix, sep, index = f.stem.rpartition("_")
        prefixes.add(prefix if sep and index.isdigit() else None)
    if len(prefixes) == 1 and None not in prefixes:
        return True
    if len(files) > 1:
        return False
    (only,) = files
    return only.stem == only.parent.name or "rosbag" in _mcap_library(only)


def _mcap_library(path: Path) -> str:
    """The ``library`` of an MCAP's header record ("" when it cannot be read)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with path.open("rb") as f:
            return str(make_reader(f).get_header().library)
    except (OSError, McapError, ValueError, EOFError):
        return ""


def separate_logs(directory: Path) -> list[Path]:
    """The logs in a directory without ``metadata.yaml`` when it is a folder of separate
    logs (``.mcap`` files not named as one bag's storage, ``.bag`` files, rosbag2 bags in
    subdirectories), not a bag whose recorder did not finish; else ``[]``."""
    mcaps = tuple(sorted(directory.glob("*.mcap")))
    others = sorted(directory.glob("*.bag")) + sorted(
        d for d in directory.iterdir() if d.is_dir() and (d / "metadata.yaml").is_file()
    )
    if mcaps and _split_storage_names(mcaps) and not others:
        return []
    return sorted([*mcaps, *others])


def missing_metadata_hint(directory: Path) -> str:
    """What to do about a directory without ``metadata.yaml``, from the files in it ("" when
    it holds no storage file)."""
    logs = separate_logs(directory)
    if logs:
        patterns = sorted(
            {f"{directory}/*.{p.suffix[1:]}" if p.is_file() else f"{directory}/*/" for p in logs}
        )
        return (
            f": a folder of {len(logs)} separate log{'s' if len(logs) > 1 else ''}, not a "
            f"damaged bag; run each with `ratkf batch {' '.join(patterns)} -o OUTDIR`, or "
            f"one with `ratkf run {logs[0]} -o OUT.mcap`"
        )
    if any(directory.glob("*.mcap")):
        return (
            " (its MCAP storage files can be read: ratkf run, convert and info take "
            "--on-corrupt skip)"
        )
    if any(directory.glob("*.db3")):
        return " (ros2 bag reindex writes it)"
    return ""
