"""Whether an existing output is still the output of a job (same options, version, input)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

from ratkf_cli import __version__
from ratkf_cli.config import RunConfig
from ratkf_cli.output.writer import METADATA_NAME
from ratkf_cli.provenance import (
    PROVENANCE_KEY,
    effective_options,
    input_identity,
    options_digest,
)

__all__ = ["NO_OUTPUT", "OutputState", "is_complete_output", "output_state", "read_run_record"]

#: The reason of a job whose output does not exist yet.
NO_OUTPUT = "no output yet"

#: Reasons are kept to one line: at most this many changed options are named.
_MAX_CHANGES = 4


@dataclass(frozen=True, slots=True)
class OutputState:
    """What an existing output is worth for a job.

    Attributes:
        complete: the output is finished and made by this ratkf with these options from
            this input: the job can be skipped.
        reason: why it is not complete (``"no output yet"``, ``"options changed: …"``,
            ``"input changed: …"``, …), or ``"complete"``.
        options_sha256: the job's canonical options digest (see
            :func:`ratkf_cli.provenance.options_digest`).
    """

    complete: bool
    reason: str
    options_sha256: str


def read_run_record(path: Path) -> dict[str, str] | None:
    """The ``"ratkf"`` metadata record of a finished output, or ``None``.

    ``None`` when the file is missing, not an MCAP, has no summary section (a run that
    did not finish) or has no ``"ratkf"`` record (not a ratkf output).
    """
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            if reader.get_summary() is None:
                return None
            for record in reader.iter_metadata():
                if record.name == METADATA_NAME:
                    return dict(record.metadata)
    except (OSError, McapError, ValueError, EOFError):
        return None
    return None


def is_complete_output(path: Path) -> bool:
    """Whether ``path`` is a finished ratkf output (MCAP summary and ``ratkf`` metadata)."""
    return read_run_record(path) is not None


def output_state(config: RunConfig) -> OutputState:
    """Compare the output of ``config`` (if any) with what a run of ``config`` would make.

    The output is complete when it is a finished ratkf output whose recorded provenance
    has this ratkf version, the same canonical options digest and the same input
    identity: size and modification time of the input file(s), or with
    ``config.hash_input`` its SHA-256 (a touched but unchanged input is then complete).
    """
    options = effective_options(config)
    digest = options_digest(options, __version__)

    def stale(reason: str) -> OutputState:
        return OutputState(False, reason, digest)

    output = config.output_path
    if not output.exists():
        return stale(NO_OUTPUT)
    record = read_run_record(output)
    if record is None:
        return stale("output is unfinished or not a ratkf output")
    try:
        recorded = json.loads(record[PROVENANCE_KEY])
        old_version = str(recorded["ratkf_version"])
        old_digest = str(recorded["options_sha256"])
        old_options = dict(recorded["options"])
        old_input = dict(recorded["input"])
    except (KeyError, TypeError, ValueError):
        return stale("output records no options (made by an older ratkf)")
    if old_version != __version__:
        return stale(f"output made by ratkf {old_version}, this is {__version__}")
    if old_digest != digest:
        return stale("options changed: " + _changes(old_options, options))
    problem = _input_change(old_input, input_identity(config.input_path, content=config.hash_input))
    if problem is not None:
        return stale(problem)
    return OutputState(True, "complete", digest)


def _input_change(old: dict[str, Any], new: dict[str, Any]) -> str | None:
    """Why the input is not the one the output was made from, or ``None``."""
    if new.get("missing"):
        return "input cannot be read"
    if "sha256" in new:
        if "sha256" not in old:
            return "input changed: no content hash recorded (made without --check-content)"
        return None if old["sha256"] == new["sha256"] else "input changed: other content"
    if "size" in new and "size" in old:
        if old["size"] != new["size"]:
            return f"input changed: size {old['size']} -> {new['size']} bytes"
        if old.get("mtime_ns") != new["mtime_ns"]:
            return "input changed: modified since the output was made"
        return None
    if "files" in new and "files" in old:
        if old["files"] != new["files"]:
            return "input changed: files of the bag directory differ in name, size or time"
        return None
    return "input changed: a file is now a directory or the other way round"


def _flatten(options: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in options.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _changes(old: dict[str, Any], new: dict[str, Any]) -> str:
    """``"filter.init_depth_m 3.0 -> 5.0, methods ['rational'] -> ['ekf']"``."""
    a, b = _flatten(old), _flatten(new)
    changed = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    if not changed:
        return "recorded digest differs"
    text = ", ".join(f"{k} {a.get(k)!r} -> {b.get(k)!r}" for k in changed[:_MAX_CHANGES])
    if len(changed) > _MAX_CHANGES:
        text += f" and {len(changed) - _MAX_CHANGES} more"
    return text
