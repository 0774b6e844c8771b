"""One entry point, :func:`open_log`, over every supported log container.

:func:`open_log` picks a backend (:class:`ratkf_cli.logio.backend.LogBackend`):

- rosbags' AnyReader for a ROS 1 ``.bag``, a rosbag2 directory (sqlite3 or MCAP
  storage, one or several files), a bare ``.db3`` and a bare ros2-profile CDR ``.mcap``;
- the ``mcap`` reader for any other bare MCAP: profile ``ros1`` (``ros1msg``), protobuf
  and JSON (Foxglove schemas), or channels of mixed encodings;
- :class:`~ratkf_cli.logio.tum_folder.TumFolderBackend` for a TUM RGB-D folder (``rgb.txt``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

from ratkf_cli.errors import LogReadError
from ratkf_cli.logio.backend import LogBackend, topics_from_channels
from ratkf_cli.logio.mcap_backend import McapBackend, is_plain_ros2_mcap
from ratkf_cli.logio.mcap_merge import MergedMcapBackend
from ratkf_cli.logio.mcap_recover import RecoveringMcapBackend
from ratkf_cli.logio.records import (
    AttachmentInfo,
    AttachmentRecord,
    ChannelInfo,
    Loss,
    MetadataRecord,
    RawMessage,
    TopicInfo,
)
from ratkf_cli.logio.rosbag2_storage import missing_metadata_hint, recoverable_mcaps
from ratkf_cli.logio.rosbags_backend import DEFAULT_TYPESTORE, RosbagsBackend
from ratkf_cli.logio.tum_folder import TumFolderBackend, is_tum_folder
from ratkf_cli.skips import SkipReason

__all__ = ["DEFAULT_TYPESTORE", "ON_CORRUPT", "Log", "Loss", "open_log"]

_T = TypeVar("_T")

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_ROSBAG_MAGIC = b"#ROSBAG V2.0\n"


def _check_path(path: Path) -> None:
    if not path.exists():
        raise LogReadError(f"{path}: no such file or directory")
    if path.is_dir():
        if not (path / "metadata.yaml").exists():
            raise LogReadError(
                f"{path}: not a rosbag2 directory (no metadata.yaml){missing_metadata_hint(path)}"
            )
        return
    if path.name == "metadata.yaml":
        raise LogReadError(
            f"{path}: is the metadata file of a rosbag2 bag; give the bag's directory "
            f"instead: {path.parent}"
        )
    if path.stat().st_size == 0:
        raise LogReadError(f"{path}: empty file")
    try:
        with path.open("rb") as f:
            f.read(1)
    except OSError as err:
        raise LogReadError(f"{path}: cannot read: {err.strerror}") from err


def _has_magic(path: Path, magic: bytes) -> bool:
    with path.open("rb") as f:
        return f.read(len(magic)) == magic


class Log:
    """An open log: topics, raw messages in log-time order, and decoding.

    Use :func:`open_log` to make one. Messages are streamed, never loaded whole.

    Args:
        backend: the container reader.
    """

    def __init__(self, backend: LogBackend, corrupt_hint: str = "") -> None:
        self._backend = backend
        self.path = backend.path
        self._corrupt_hint = corrupt_hint

    # -- context manager ------------------------------------------------------------------
    def __enter__(self) -> Log:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Release the underlying files."""
        self._backend.close()

    # -- metadata -------------------------------------------------------------------------
    @property
    def container(self) -> str:
        """``rosbag1``, ``rosbag2``, ``mcap`` or ``db3`` (bare files)."""
        return self._backend.container

    @property
    def profile(self) -> str:
        """``ros1``, ``ros2``, or the MCAP profile as stored (``""`` for none)."""
        return self._backend.profile

    @property
    def warnings(self) -> tuple[str, ...]:
        """Problems found while opening that do not stop reading (e.g. the typestore
        used for a rosbag2 without definitions), one line each."""
        return self._backend.warnings

    @property
    def losses(self) -> tuple[Loss, ...]:
        """Data that could not be read (``on_corrupt="skip"`` on a damaged MCAP), else ()."""
        return self._backend.losses

    @property
    def start_ns(self) -> int:
        """Log time of the first message, ns (0 for an empty log)."""
        return self._backend.start_ns

    @property
    def end_ns(self) -> int:
        """Log time of the last message, ns (0 for an empty log)."""
        return self._backend.end_ns

    @property
    def message_count(self) -> int:
        """Number of messages in the log."""
        return self._backend.message_count

    def channels(self) -> list[ChannelInfo]:
        """Every stored channel (connection) with its schema as stored."""
        return self._backend.channels()

    def topics(self) -> list[TopicInfo]:
        """Every topic with its type, message count and serialisation, sorted by name."""
        return topics_from_channels(self._backend.channels())

    @property
    def encodings(self) -> tuple[str, ...]:
        """The message encodings present (``cdr``, ``ros1``, ``protobuf``, ``json``), sorted."""
        return tuple(sorted({c.message_encoding for c in self._backend.channels()}))

    def schema_text(self, msgtype: str) -> str:
        """The ROS 2 ``.msg`` text of ``msgtype`` with its dependencies (ros2msg schema)."""
        return self._backend.schema_text(msgtype)

    # -- messages -------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Stream raw messages in log-time order.

        Args:
            topics: restrict to these topics; ``None`` for every topic.

        Raises:
            LogReadError: the log is damaged past the messages already given.
        """
        return self._hinted(lambda: self._backend.messages(topics))

    def metadata_records(self) -> list[MetadataRecord]:
        """The MCAP metadata records (name and string map), in file order; those of every
        ``.mcap`` storage file of a rosbag2 directory in turn. ROS 1 bags and sqlite3
        storage have none (``[]``).

        Raises:
            LogReadError: a record cannot be read (damaged file).
        """
        return list(self._hinted(lambda: iter(self._backend.metadata_records())))

    def attachments(self) -> Iterator[AttachmentRecord]:
        """Stream the MCAP attachments (name, media type, times in ns, bytes), in file
        order, like :meth:`metadata_records`. Reading them does not disturb a running
        :meth:`messages` stream.

        Raises:
            LogReadError: an attachment cannot be read (damaged file).
        """
        return self._hinted(self._backend.attachments)

    def attachment_infos(self) -> Iterator[AttachmentInfo]:
        """:meth:`attachments` without their bytes: name, media type, size and times, from
        the file's attachment index when it is complete (no attachment is read then).

        Raises:
            LogReadError: an attachment cannot be read (damaged file).
        """
        return self._hinted(self._backend.attachment_infos)

    def _hinted(self, items: Callable[[], Iterator[_T]]) -> Iterator[_T]:
        """What ``items()`` gives, as a generator (nothing runs before the first item); a
        :class:`LogReadError` gets the ``--on-corrupt`` hint when it applies."""
        try:
            yield from items()
        except LogReadError as err:
            if not self._corrupt_hint:
                raise
            raise LogReadError(f"{err}{self._corrupt_hint}") from err

    def decode(self, msg: RawMessage) -> Any:
        """Deserialise a raw message: a rosbags object for ROS messages (ROS 1 and ROS 2
        alike), a protobuf message, or a JSON message with attribute access.

        Raises:
            LogReadError: the bytes do not decode as ``msg.msgtype``.
        """
        return self._backend.decode(msg)

    def to_cdr(self, msg: RawMessage) -> bytes:
        """The message as ROS 2 CDR bytes (converted from ROS 1 when needed).

        Raises:
            LogReadError: a protobuf or JSON message, or a failed conversion.
        """
        return self._backend.to_cdr(msg)


#: What to do with a damaged log: stop with an error, or skip what cannot be read.
ON_CORRUPT = ("stop", "skip")

_SKIP_HINT = " (ratkf run, convert and info take --on-corrupt skip to read what is readable)"


def open_log(path: str | Path, on_corrupt: str = "stop") -> Log:
    """Open a log for reading.

    Args:
        path: a ROS 1 ``.bag`` (uncompressed, bz2 or lz4 chunks), a rosbag2 directory
            (sqlite3 or MCAP storage), a bare ``.db3``, a bare ``.mcap`` (ros2msg/CDR,
            ros1msg, protobuf or JSON schemas), or a TUM RGB-D folder (``rgb.txt``; see
            :mod:`ratkf_cli.logio.tum_folder`).
        on_corrupt: ``stop``: a damaged file raises :class:`LogReadError` (at open or when
            the damage is reached); ``skip``: a bare MCAP file, or the MCAP storage
            files of a rosbag2 directory (found without ``metadata.yaml`` too; several
            are merged by log time), is streamed in recovery mode (bad chunks skipped, a
            damaged tail dropped, every loss in :attr:`Log.losses`). Other containers
            have no recovery mode: they stop.

    Returns:
        An open :class:`Log` (a context manager).

    Raises:
        LogReadError: missing, empty, unreadable, unindexed or unsupported file, naming
            the path.
    """
    if on_corrupt not in ON_CORRUPT:
        raise ValueError(f"on_corrupt must be one of {ON_CORRUPT}, got {on_corrupt!r}")
    p = Path(path)
    if is_tum_folder(p):  # a folder of files: read whole or not at all, whatever on_corrupt
        return Log(TumFolderBackend(p))
    if p.is_dir() and on_corrupt == "skip":
        files = recoverable_mcaps(p)
        if files:
            return Log(_recovering_bag(p, files))
    _check_path(p)
    if p.is_file() and p.suffix != ".bag" and _has_magic(p, _ROSBAG_MAGIC):
        raise LogReadError(
            f"{p}: is a ROS 1 bag but its name does not end in .bag (rename it to read it)"
        )
    if p.is_file() and _has_magic(p, _MCAP_MAGIC):
        if on_corrupt == "skip":
            return Log(RecoveringMcapBackend(p))
        try:
            # rosbags recognises an MCAP by its .mcap suffix and reads only ros2 CDR
            if p.suffix != ".mcap" or not is_plain_ros2_mcap(p):
                return Log(McapBackend(p), corrupt_hint=_SKIP_HINT)
            return Log(RosbagsBackend(p), corrupt_hint=_SKIP_HINT)
        except LogReadError as err:
            raise LogReadError(f"{err}{_SKIP_HINT}") from err
    try:
        backend = RosbagsBackend(p)
    except LogReadError as err:
        if p.is_dir() and _recoverable(p):
            raise LogReadError(f"{err}{_SKIP_HINT}") from err
        raise
    # a rosbag2 directory with MCAP storage: skip would read it in recovery mode
    mcap_bag = p.is_dir() and bool(backend.mcap_files)
    return Log(backend, corrupt_hint=_SKIP_HINT if mcap_bag else "")


def _recoverable(directory: Path) -> bool:
    """A rosbag2 directory that ``on_corrupt="skip"`` would read in recovery mode."""
    return bool(recoverable_mcaps(directory))


def _recovering_bag(
    bag: Path, files: tuple[Path, ...]
) -> RecoveringMcapBackend | MergedMcapBackend:
    """The MCAP storage files of ``bag`` in recovery mode: one reader, or one per file
    merged by log time. Of several files, one with nothing readable (the empty last file
    of a recorder killed as it split) is a loss, not an error.

    Raises:
        LogReadError: no file is readable.
    """
    if len(files) == 1:
        _check_path(files[0])
        return RecoveringMcapBackend(files[0], bag=bag)
    parts: list[RecoveringMcapBackend] = []
    unreadable: list[Loss] = []
    try:
        for f in files:
            try:
                _check_path(f)
                parts.append(RecoveringMcapBackend(f))
            except LogReadError as err:
                unreadable.append(Loss(SkipReason.MCAP_UNREADABLE_FILE, str(err)))
    except BaseException:
        for part in parts:
            part.close()
        raise
    if not parts:
        raise LogReadError(f"{bag}: no storage file is readable: {unreadable[0].detail}")
    return MergedMcapBackend(parts, bag, tuple(unreadable))
