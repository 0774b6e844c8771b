"""Output linear in the log's length, on a 2-minute log (``ratkf simulate --scenario loop``
at 1 Hz, 120 images and some 3,800 landmarks: about 10 map parts, most of them retired
before the end).

The final map written after the last image (split into parts of one log time, retired
landmarks gathered back from disk) equals, bit for bit, the map a run with
``--map-every 1`` ends with; each landmark is retired at most once, the clouds hold the
final map once, and every final estimate is the landmark's latest ``/landmarks`` row.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ratkf_cli.cli import main
from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.evaluation.output_log import read_run_output
from ratkf_cli.output import publication
from ratkf_cli.output.cloud import CLOUD_DTYPE

#: Landmarks per map message in these runs: small, so the final map has many parts.
PART = 400


@pytest.fixture(scope="module")
def long_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("long") / "loop.mcap"
    args = ["simulate", str(log), "--scenario", "loop", "--seconds", "120", "--fps", "1"]
    result = CliRunner().invoke(main, [*args, "--resolution", "160x120"])
    assert result.exit_code == 0, result.output
    return log


def _run(log: Path, out: Path, *extra: str) -> Path:
    args = ["run", str(log), "-o", str(out), "--method", "rational"]
    result = CliRunner().invoke(main, [*args, "--no-copy-input", "--quiet", *extra])
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def runs(long_log: Path) -> tuple[Path, Path]:
    mp = pytest.MonkeyPatch()
    mp.setattr(publication, "MAP_PART_LANDMARKS", PART)
    try:
        final_only = _run(long_log, long_log.with_name("final.mcap"))
        every = _run(long_log, long_log.with_name("every.mcap"), "--map-every", "1")
    finally:
        mp.undo()
    return final_only, every


def _messages(path: Path) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
            if channel.topic.startswith("/ratkf/rational/"):
                out[channel.topic.split("/")[3]].append((message.log_time, msg))
    return out


def _assert_tables_equal(a: LandmarkTable, b: LandmarkTable) -> None:
    for name in LandmarkTable.__slots__:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        # to the bit: compare the bytes (NaN-safe, -0.0 differs from 0.0)
        assert x.tobytes() == y.tobytes(), name


def _maps_at(path: Path, stamps: set[int]) -> dict[int, LandmarkTable]:
    """The ``/ratkf/rational/map`` messages at ``stamps`` joined per stamp, rows by id
    (only these are decoded: a ``--map-every 1`` output holds a map per image)."""
    parts: dict[int, list[Any]] = defaultdict(list)
    with path.open("rb") as f:
        reader = make_reader(f)
        for _s, _c, message in reader.iter_messages(topics=["/ratkf/rational/map"]):
            if message.log_time in stamps:
                parts[message.log_time].append(message.data)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schema = next(s for s in summary.schemas.values() if s.name == "ratkf_msgs/msg/LandmarkArray")
    decode = DecoderFactory().decoder_for("cdr", schema)
    assert decode is not None
    return {t: _join([_table(decode(d)) for d in data]) for t, data in parts.items()}


def _table(msg: Any) -> LandmarkTable:
    lms = msg.landmarks
    return LandmarkTable(
        ids=np.array([lm.id for lm in lms], dtype=np.uint64),
        positions_xyz=np.array([[lm.position.x, lm.position.y, lm.position.z] for lm in lms]),
        covariances=np.array([lm.covariance for lm in lms]).reshape(-1, 3, 3),
        status=np.array([lm.status for lm in lms], dtype=np.uint8),
        sightings=np.array([lm.sightings for lm in lms], dtype=np.uint32),
        updates=np.array([lm.updates for lm in lms], dtype=np.uint32),
        first_stamp_ns=np.array(
            [lm.first_stamp.sec * 10**9 + lm.first_stamp.nanosec for lm in lms], dtype=np.int64
        ),
        first_uv=np.array([[lm.first_u, lm.first_v] for lm in lms], dtype=np.float32),
        last_r=np.array([lm.last_r for lm in lms]),
        nis=np.array([lm.nis for lm in lms]),
    )


def _join(parts: list[LandmarkTable]) -> LandmarkTable:
    joined = [np.concatenate([getattr(p, f) for p in parts]) for f in LandmarkTable.__slots__]
    order = np.argsort(joined[0], kind="stable")
    return LandmarkTable(*(a[order] for a in joined))


def test_final_map_equals_the_map_every_1_run(runs: tuple[Path, Path]) -> None:
    final_only, every = runs
    a = read_run_output(final_only)
    fa = a.methods["rational"]
    stamps = a.camera_track.stamps_ns
    assert len(fa.final_map) > 3 * PART  # a long log: many parts
    assert fa.final_stamp_ns == int(stamps[-1])
    assert len(fa.snapshots) == 1  # the default: the final map only
    assert len(np.unique(fa.final_map.ids)) == len(fa.final_map)
    # the map-every-1 run: a map at every image; its last equals the final map to the bit
    with every.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    (channel,) = [c for c in summary.channels.values() if c.topic == "/ratkf/rational/map"]
    assert summary.statistics is not None
    assert summary.statistics.channel_message_counts[channel.id] >= len(stamps)
    picked = {int(t) for t in stamps[:: len(stamps) // 5]} | {int(stamps[-1])}
    maps = _maps_at(every, picked)
    _assert_tables_equal(maps[int(stamps[-1])], fa.final_map)
    # earlier snapshots: every landmark created so far, once, and the map only grows
    sizes = [len(maps[t]) for t in sorted(maps)]
    assert sizes == sorted(sizes)
    for t in sorted(maps):
        snap = maps[t]
        assert len(np.unique(snap.ids)) == len(snap)
        assert (snap.first_stamp_ns <= t).all()
        assert int((fa.final_map.first_stamp_ns <= t).sum()) == len(snap)


def test_output_topics_hold_each_final_estimate_a_bounded_number_of_times(
    runs: tuple[Path, Path],
) -> None:
    final_only, _ = runs
    topics = _messages(final_only)
    final = read_run_output(final_only).methods["rational"].final_map
    last = max(t for t, _ in topics["landmarks"])
    # the final map: parts of one log time, the last image's, each at most PART landmarks
    parts = topics["map"]
    assert {t for t, _ in parts} == {last} and len(parts) == -(-len(final) // PART)
    assert all(len(m.landmarks) <= PART for _, m in parts)
    # retired: each landmark at most once, with its final estimate
    retired = [lm for _, m in topics["retired"] for lm in m.landmarks]
    ids = [lm.id for lm in retired]
    assert len(set(ids)) == len(ids) and len(ids) > len(final) // 2
    rows = np.searchsorted(final.ids, ids)
    np.testing.assert_array_equal(final.ids[rows], ids)
    positions = np.array([[lm.position.x, lm.position.y, lm.position.z] for lm in retired])
    assert positions.tobytes() == final.positions_xyz[rows].tobytes()
    assert all(lm.status != 0 for lm in retired)  # lost (or diverged), never tracked
    # the clouds of the run hold the final map, each landmark once
    points = [np.frombuffer(bytes(m.data), dtype=CLOUD_DTYPE) for _, m in topics["cloud"]]
    cloud_ids = np.concatenate([p["id"] for p in points])
    assert sorted(cloud_ids.tolist()) == final.ids.astype(np.uint32).tolist()
    # ellipsoids at most 5 times per second of log time (1 fps: every image), and at the
    # last image; each message replaces the previous one
    stamps = [t for t, _ in topics["ellipsoids"]]
    assert stamps == [t for t, _ in topics["landmarks"]] and stamps[-1] == last
    assert all(m.markers[0].action == 3 for _, m in topics["ellipsoids"])  # DELETEALL
    # every final estimate is the landmark's latest /landmarks row (the per-image topic)
    latest: dict[int, Any] = {}
    for _, m in topics["landmarks"]:
        for lm in m.landmarks:
            latest[lm.id] = lm
    assert sorted(latest) == final.ids.tolist()
    expected = np.array([[*latest[i].covariance] for i in final.ids.tolist()])
    assert expected.tobytes() == final.covariances.reshape(-1, 9).tobytes()


def test_ellipsoids_at_most_five_per_second_of_log_time() -> None:
    ms = 1_000_000
    stamps = [0, 33 * ms, 100 * ms, 199 * ms, 200 * ms, 450 * ms, 460 * ms, 700 * ms]
    drawn, last = [], None
    for t in stamps:
        if publication.ellipsoids_due(t, last):
            drawn.append(t)
            last = t
    assert drawn == [0, 200 * ms, 450 * ms, 700 * ms]
