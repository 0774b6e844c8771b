"""What ``ratkf report`` reads from a run output: per-image diagnostics and the verdicts.

The landmarks (final map) and the camera path come from
:func:`ratkf_cli.evaluation.output_log.read_run_output`; this module adds what that
reader leaves out: every update's NIS, r and depth σ, the per-image counts, and the
health verdict the run recorded on ``/diagnostics``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from numpy.typing import NDArray

from ratkf_cli.evaluation.errors import EvalError
from ratkf_cli.evaluation.output_log import RunOutput, read_run_output
from ratkf_cli.health import Health
from ratkf_cli.topics import DIAGNOSTICS_TOPIC, INPUT_STATUS_NAME, diagnostics_topic, status_method

__all__ = ["FrameSeries", "ReportData", "UpdateSeries", "read_report_data"]

_NS = 1_000_000_000


@dataclass(frozen=True, slots=True, eq=False)
class FrameSeries:
    """Per-image counts of one method.

    Attributes:
        stamps_ns: ``(F,)`` int64 image stamps, ns.
        updated: ``(F,)`` applied updates.
        rejected: ``(F,)`` rejected updates.
        corrected: ``(F,)`` updates with r < 1.
    """

    stamps_ns: NDArray[np.int64]
    updated: NDArray[np.int64]
    rejected: NDArray[np.int64]
    corrected: NDArray[np.int64]


@dataclass(frozen=True, slots=True, eq=False)
class UpdateSeries:
    """Every update of one method (rejected ones included), in log order.

    Attributes:
        stamps_ns: ``(U,)`` int64 image stamp, ns.
        landmark_ids: ``(U,)`` uint64.
        nis: ``(U,)`` normalised innovation squared.
        r: ``(U,)`` applied coefficient (0 = not applied).
        sigma_depth: ``(U,)`` depth σ after the update, m.
        depth_after: ``(U,)`` depth in the current camera after the update, m.
    """

    stamps_ns: NDArray[np.int64]
    landmark_ids: NDArray[np.uint64]
    nis: NDArray[np.float64]
    r: NDArray[np.float64]
    sigma_depth: NDArray[np.float64]
    depth_after: NDArray[np.float64]

    @property
    def applied(self) -> NDArray[np.bool_]:
        """Updates that changed the state (``r > 0``)."""
        out: NDArray[np.bool_] = self.r > 0.0
        return out

    def last_depth_sigma(
        self,
    ) -> tuple[NDArray[np.uint64], NDArray[np.float64], NDArray[np.float64]]:
        """``(ids, depth σ m, σ/depth)`` after each landmark's last applied update (ids
        sorted)."""
        ok = self.applied
        ids, sd, depth = self.landmark_ids[ok], self.sigma_depth[ok], self.depth_after[ok]
        # the last occurrence of each id: unique over the reversed arrays
        unique_ids, first = np.unique(ids[::-1], return_index=True)
        last = ids.size - 1 - first
        d = np.abs(depth[last])
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(d > 0, sd[last] / d, np.inf)
        return unique_ids, sd[last], ratio


@dataclass(frozen=True, slots=True, eq=False)
class ReportData:
    """Everything a report shows.

    Attributes:
        run: landmarks, camera path and configuration (``read_run_output``).
        frames: per method, per-image counts.
        updates: per method, every update.
        health: per method, the verdict recorded on the last ``/diagnostics`` (absent for
            outputs of ratkf versions without it).
        skipped: input messages skipped, per reason (the last ``ratkf/input`` status).
    """

    run: RunOutput
    frames: dict[str, FrameSeries]
    updates: dict[str, UpdateSeries]
    health: dict[str, Health] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)


def _ns(t: Any) -> int:
    return int(t.sec) * _NS + int(t.nanosec)


def read_report_data(path: Path) -> ReportData:
    """Read a ``ratkf run`` output for its report.

    Raises:
        EvalError: missing or unreadable file, not a ratkf output.
    """
    run = read_run_output(path)
    methods = list(run.methods)
    frames: dict[str, list[tuple[int, int, int, int]]] = {m: [] for m in methods}
    rows: dict[str, list[NDArray[np.float64]]] = {m: [] for m in methods}
    ids: dict[str, list[NDArray[np.uint64]]] = {m: [] for m in methods}
    health: dict[str, Health] = {}
    skipped: dict[str, int] = {}
    topics = [diagnostics_topic(m) for m in methods] + [DIAGNOSTICS_TOPIC]
    try:
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _s, channel, _m, msg in reader.iter_decoded_messages(
                topics=topics, log_time_order=True
            ):
                if channel.topic == DIAGNOSTICS_TOPIC:
                    _read_status(msg, health, skipped)
                    continue
                m = channel.topic.split("/")[2]
                stamp = _ns(msg.header.stamp)
                frames[m].append((stamp, msg.updated, msg.rejected, msg.corrected))
                u = msg.updates
                ids[m].append(np.array([x.landmark_id for x in u], dtype=np.uint64))
                rows[m].append(
                    np.array(
                        [(x.nis, x.r, x.sigma_depth, x.depth_after) for x in u],
                        dtype=np.float64,
                    ).reshape(len(u), 4)
                )
    except (McapError, OSError, ValueError, KeyError, EOFError) as err:
        raise EvalError(f"{path}: cannot read the output MCAP: {err}") from err
    frame_series = {}
    update_series = {}
    for m in methods:
        f_arr = np.array(frames[m], dtype=np.int64).reshape(-1, 4)
        frame_series[m] = FrameSeries(f_arr[:, 0], f_arr[:, 1], f_arr[:, 2], f_arr[:, 3])
        data = np.concatenate(rows[m]) if rows[m] else np.zeros((0, 4))
        sizes = [r.shape[0] for r in rows[m]]
        update_series[m] = UpdateSeries(
            stamps_ns=np.repeat(f_arr[:, 0], sizes) if sizes else np.zeros(0, np.int64),
            landmark_ids=np.concatenate(ids[m]) if ids[m] else np.zeros(0, np.uint64),
            nis=data[:, 0].copy(),
            r=data[:, 1].copy(),
            sigma_depth=data[:, 2].copy(),
            depth_after=data[:, 3].copy(),
        )
    return ReportData(run, frame_series, update_series, health, skipped)


def _read_status(msg: Any, health: dict[str, Health], skipped: dict[str, int]) -> None:
    """Keep the latest verdict of each method and the latest skip counts."""
    for status in msg.status:
        values = {kv.key: kv.value for kv in status.values}
        method = status_method(status.name)
        if status.name == INPUT_STATUS_NAME:
            skipped.clear()
            skipped.update({k: int(v) for k, v in values.items() if v.isdigit()})
        elif method is not None and "health_json" in values:
            try:
                health[method] = Health.from_dict(json.loads(values["health_json"]))
            except (ValueError, KeyError, TypeError):
                continue  # a damaged verdict is shown as none
