"""``ratkf batch --manifest FILE.toml``: inputs with run options of their own.

A manifest is a TOML file::

    [defaults]                      # optional: options of every entry
    method = ["ekf", "rational"]

    [[log]]                         # one entry per group of inputs
    input = "robot_a/*.mcap"        # a path or glob, or a list of them
    extrinsics = "0.1 0 0.2 -0.5 0.5 -0.5 0.5"

    [[log]]
    input = ["robot_b/day1.bag", "robot_b/day2.bag"]
    pose-topic = "/odom"

Option keys are ``ratkf run`` flag names (``init-depth`` or ``init_depth``). Relative
paths (inputs, ``intrinsics``) are relative to the manifest's directory. This module
reads the file's structure; the CLI converts and checks the option values.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ratkf_cli.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["Manifest", "ManifestEntry", "read_manifest"]


@dataclass(frozen=True, slots=True)
class ManifestEntry:
    """One ``[[log]]`` table.

    Attributes:
        label: how errors name it: ``"fleet.toml [[log]] 2"``.
        inputs: its input paths or glob patterns, relative ones made relative to the
            manifest's directory.
        options: its option keys (as written) and TOML values.
    """

    label: str
    inputs: tuple[str, ...]
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Manifest:
    """A parsed manifest.

    Attributes:
        path: the file.
        defaults: the ``[defaults]`` table (option keys as written, TOML values).
        entries: the ``[[log]]`` tables in file order.
    """

    path: Path
    defaults: dict[str, Any]
    entries: tuple[ManifestEntry, ...]

    @property
    def base(self) -> Path:
        """The directory relative paths are taken from."""
        return self.path.parent


def read_manifest(path: Path) -> Manifest:
    """Read and check the structure of a manifest (not yet the option values).

    Raises:
        ConfigError: missing or unreadable file, bad TOML, a top-level key other than
            ``defaults`` and ``log``, no ``[[log]]``, an entry without ``input`` or with an
            input that is not a path or a list of paths; the message names the entry.
    """
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(f"{path}: no such manifest file") from err
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read manifest: {err}") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err
    unknown = sorted(set(data) - {"defaults", "log"})
    if unknown:
        raise ConfigError(
            f"{path}: unknown top-level key {unknown[0]!r} (expected [defaults] and [[log]])"
        )
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        raise ConfigError(f"{path}: 'defaults' must be a table ([defaults])")
    tables = data.get("log")
    if not isinstance(tables, list) or not tables:
        raise ConfigError(f"{path}: no [[log]] entry")
    entries = []
    for number, table in enumerate(tables, start=1):
        label = f"{path} [[log]] {number}"
        if not isinstance(table, dict):
            raise ConfigError(f"{label}: must be a table")
        options = dict(table)
        raw = options.pop("input", None)
        patterns = [raw] if isinstance(raw, str) else raw
        if (
            not isinstance(patterns, list)
            or not patterns
            or not all(isinstance(p, str) and p for p in patterns)
        ):
            raise ConfigError(f"{label}: 'input' must be a path or glob, or a list of them")
        inputs = tuple(str(path.parent / p) if not Path(p).is_absolute() else p for p in patterns)
        entries.append(ManifestEntry(f"{label} ({patterns[0]})", inputs, options))
    return Manifest(path, dict(defaults), tuple(entries))
