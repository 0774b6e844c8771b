"""What an output was made from: the effective options, the ratkf version, the input.

Recorded by ``ratkf run`` in the output's ``"ratkf"`` metadata record under the key
:data:`PROVENANCE_KEY` (a JSON document, see ``formats/README.md``) so that ``ratkf batch``
can tell an output that is still valid from one made with other options, by another
version, or from an input that has changed since.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ratkf_cli import __version__

if TYPE_CHECKING:
    from ratkf_cli.config import RunConfig

__all__ = [
    "PROVENANCE_KEY",
    "effective_options",
    "input_identity",
    "options_digest",
    "provenance",
]

#: Key of the provenance document in the output's ``"ratkf"`` metadata record.
PROVENANCE_KEY = "provenance"

#: Configuration fields that say where and how to write, not what is computed.
_NOT_OPTIONS = ("input_path", "output_path", "force", "hash_input")

_HASH_BLOCK = 1 << 20


def effective_options(config: RunConfig) -> dict[str, Any]:
    """The options that determine an output's content (JSON-ready).

    Every field of ``config`` but the input and output paths, ``force`` and
    ``hash_input``; with ``--intrinsics``, the SHA-256 of the calibration file in place of
    its path, so an edited calibration counts as another option and a moved one does not.
    """
    options = {k: v for k, v in config.to_metadata().items() if k not in _NOT_OPTIONS}
    if config.intrinsics_path is not None:
        # the calibration's content, not where it lies, is the option
        del options["intrinsics_path"]
        try:
            options["intrinsics_sha256"] = _sha256_file(config.intrinsics_path)
        except OSError:
            options["intrinsics_sha256"] = None
    # a JSON round trip: tuples become lists, as they are when read back from an output
    result: dict[str, Any] = json.loads(json.dumps(options, sort_keys=True))
    return result


def options_digest(options: dict[str, Any], version: str) -> str:
    """Canonical SHA-256 (hex) of ``options`` and the ratkf ``version``.

    Canonical: JSON with sorted keys and no spaces, so equal options give equal digests
    whatever their order.
    """
    text = json.dumps(
        {"options": options, "ratkf_version": version}, sort_keys=True, separators=(",", ":")
    )
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def input_identity(path: Path, *, content: bool = False) -> dict[str, Any]:
    """Size and modification time (ns) of an input file, or of every file of a bag directory.

    Args:
        path: the input log (a file, or a directory whose files are listed recursively).
        content: also a SHA-256 (hex) of the bytes (of every file, with its relative name,
            for a directory); reads the whole input.

    Returns:
        ``{"size": int, "mtime_ns": int[, "sha256": str]}`` for a file,
        ``{"files": [[relative name, size, mtime_ns], ...][, "sha256": str]}`` for a
        directory; ``{"missing": True}`` when ``path`` cannot be read.
    """
    try:
        if not path.is_dir():
            st = path.stat()
            identity: dict[str, Any] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns}
            if content:
                identity["sha256"] = _sha256_file(path)
            return identity
        files = sorted(p for p in path.rglob("*") if p.is_file())
        listing = []
        digest = hashlib.sha256()
        for p in files:
            st = p.stat()
            name = p.relative_to(path).as_posix()
            listing.append([name, st.st_size, st.st_mtime_ns])
            if content:
                digest.update(name.encode("utf-8") + b"\0" + _sha256_file(p).encode() + b"\0")
        identity = {"files": listing}
        if content:
            identity["sha256"] = digest.hexdigest()
        return identity
    except OSError:
        return {"missing": True}


def provenance(config: RunConfig) -> dict[str, Any]:
    """The provenance document of a run of ``config`` (recorded before the run starts).

    Keys: ``ratkf_version``, ``options`` (:func:`effective_options`), ``options_sha256``
    (:func:`options_digest` of both) and ``input`` (:func:`input_identity`, with the
    content hash when ``config.hash_input``).
    """
    options = effective_options(config)
    return {
        "ratkf_version": __version__,
        "options": options,
        "options_sha256": options_digest(options, __version__),
        "input": input_identity(config.input_path, content=config.hash_input),
    }


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_HASH_BLOCK):
            digest.update(block)
    return digest.hexdigest()
