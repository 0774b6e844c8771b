"""The ellipsoid cache gives, map after map, the bits of a fresh ``ellipsoid_geometry`` of
each map: rows removed, added, re-ordered, a covariance changed in a single entry (or only
in the sign of a zero), non-finite rows, an empty map, an id reused for another landmark."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from output_helpers import STAMP_NS, make_frame, random_covariances, random_table
from scipy.spatial.transform import Rotation
from test_write_frame_bytes import ReferenceWriter, assert_written_as

from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.output import (
    FrameOutput,
    MethodFrame,
    OutputWriter,
    conventions,
    ellipsoids,
    finite_rows,
)
from ratkf_cli.output.ellipsoid_cache import EllipsoidCache, cannot_converge

Geometry = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def _fresh(table: LandmarkTable, keep: NDArray[np.bool_]) -> Geometry:
    """What the writer computed before the cache: every kept row decomposed."""
    n = len(table)
    eigenvalues = np.zeros((n, 3))
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    sigma_max = np.zeros(n)
    idx = np.flatnonzero(keep)
    eigenvalues[idx], quat[idx], sigma_max[idx] = ellipsoids.ellipsoid_geometry(
        table.covariances[idx]
    )
    return eigenvalues, quat, sigma_max


def _rows(table: LandmarkTable, rows: NDArray[np.intp]) -> LandmarkTable:
    """The landmarks ``rows`` of ``table`` (copies)."""
    return LandmarkTable(*(getattr(table, f)[rows] for f in LandmarkTable.__dataclass_fields__))


def _concat(*tables: LandmarkTable) -> LandmarkTable:
    return LandmarkTable(
        *(
            np.concatenate([getattr(t, f) for t in tables])
            for f in LandmarkTable.__dataclass_fields__
        )
    )


def _assert_cache_matches(tables: list[LandmarkTable]) -> None:
    """Feed ``tables`` to one cache; each result must have the fresh bits."""
    cache = EllipsoidCache()
    for i, table in enumerate(tables):
        keep = finite_rows.finite_landmark_mask(table)
        cached = cache.geometry(table.ids, table.covariances, keep)
        for got, expected in zip(cached, _fresh(table, keep), strict=True):
            assert got.shape == expected.shape, i
            assert got.tobytes() == expected.tobytes(), f"map {i}"
        assert len(cache) == int(np.count_nonzero(keep))
        for array in cached:  # the caller owns the result: scribbling on it is harmless
            array[...] = 7.0


def _map_sequence(rng: np.random.Generator) -> tuple[list[LandmarkTable], list[int]]:
    """Maps of one method, each derived from the previous one; also the rows of the second
    map that keep their id but not their geometry (a stale reuse would show there)."""
    first = random_table(rng, 200)
    # removed rows, 40 new landmarks (ids interleaved with the old ones), unchanged rest
    added = replace(random_table(rng, 40), ids=first.ids[20:60] + np.uint64(1))
    second = _concat(_rows(first, np.arange(10, 200)), added)
    second = _rows(second, np.argsort(second.ids, kind="stable"))
    old = np.flatnonzero(np.isin(second.ids, first.ids))
    second.covariances[old[0], 0, 0] *= 1.0 + 1e-9  # one entry, barely
    second.covariances[old[1], 1, 2] += 1e-3  # one off-diagonal entry (symmetrised inside)
    second.nis[old[2]] = np.nan  # dropped: not decomposed, not cached
    second.covariances[old[3]] = np.nan
    third = _rows(second, np.arange(len(second)))
    third.nis[old[2]] = 1.0  # finite again: decomposed fresh
    third.covariances[old[3]] = random_covariances(rng, 1)[0]
    third.covariances[old[4], 0, 1] = third.covariances[old[4], 1, 0] = 0.0
    fourth = _rows(third, np.arange(len(third)))
    fourth.covariances[old[4], 0, 1] = -0.0  # same value, other bits: not reused
    # rows out of id order, an id moved to another landmark, a repeated id
    fifth = _rows(fourth, rng.permutation(len(fourth)))
    fifth.ids[0], fifth.ids[1] = fifth.ids[1], fifth.ids[0]
    fifth.ids[2] = fifth.ids[3]
    empty = _rows(fifth, np.arange(0))
    after_empty = _rows(fifth, np.arange(len(fifth)))
    tables = [first, second, third, fourth, fifth, empty, after_empty, after_empty]
    return tables, [int(old[0]), int(old[1])]


def test_map_sequence_equals_fresh_geometry(rng: np.random.Generator) -> None:
    tables, changed = _map_sequence(rng)
    _assert_cache_matches(tables)

    # The sequence can catch a stale row: the changed rows of the second map keep their
    # id but not their geometry, so reusing the first map's geometry by id would differ.
    first, second = tables[0], tables[1]
    for row in changed:
        before = np.flatnonzero(first.ids == second.ids[row])
        assert before.size == 1
        old = ellipsoids.ellipsoid_geometry(first.covariances[before])
        new = ellipsoids.ellipsoid_geometry(second.covariances[[row]])
        assert old[0].tobytes() != new[0].tobytes()


def test_cache_reuses_the_unchanged_rows(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Unchanged rows are not decomposed again (the point of the cache)."""
    table = random_table(rng, 100)
    keep = np.ones(100, dtype=bool)
    cache = EllipsoidCache()
    cache.geometry(table.ids, table.covariances, keep)
    table.covariances[3, 2, 2] += 1.0
    expected = _fresh(table, keep)
    decomposed: list[int] = []
    geometry = ellipsoids.ellipsoid_geometry

    def counting(covariances: NDArray[np.float64]) -> Geometry:
        decomposed.append(len(covariances))
        return geometry(covariances)

    monkeypatch.setattr(ellipsoids, "ellipsoid_geometry", counting)
    result = cache.geometry(table.ids, table.covariances, keep)
    assert decomposed == [1]
    for got, want in zip(result, expected, strict=True):
        assert got.tobytes() == want.tobytes()

    shuffled = _rows(table, rng.permutation(100))  # ids out of order: found all the same
    cache.geometry(shuffled.ids, shuffled.covariances, keep)
    keep[:10] = False
    cache.geometry(shuffled.ids, shuffled.covariances, keep)
    assert decomposed == [1]


def test_geometry_of_a_row_does_not_depend_on_its_batch(rng: np.random.Generator) -> None:
    """The cache's premise: a subset's geometry is the subset of the batch's, bit for bit,
    also for quaternions of a batch that mixes frames taking scipy's validated path (noise
    above 1e-13) with frames that alone would take the unvalidated one."""
    matrices = Rotation.random(600, random_state=rng).as_matrix()
    noise = rng.choice(np.array([0.0, 1e-15, 5e-14, 3e-13, 1e-12, 1e-9, 1e-3]), size=600)
    matrices = matrices + rng.normal(size=matrices.shape) * noise[:, None, None]
    full = conventions.rotation_quat_xyzw(matrices)
    for rows in (noise <= 5e-14, noise > 1e-12, rng.random(600) < 0.3, np.arange(600) == 5):
        assert conventions.rotation_quat_xyzw(matrices[rows]).tobytes() == full[rows].tobytes()

    covariances = random_covariances(rng, 400)
    covariances[:50] = np.diag([1e-6, 1e-6, 25.0])  # repeated eigenvalues
    whole = ellipsoids.ellipsoid_geometry(covariances)
    rows = rng.random(400) < 0.3
    for part, expected in zip(ellipsoids.ellipsoid_geometry(covariances[rows]), whole, strict=True):
        assert part.tobytes() == expected[rows].tobytes()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), steps=st.integers(1, 6))
def test_random_edits_equal_fresh_geometry(seed: int, steps: int) -> None:
    rng = np.random.default_rng(seed)
    table = random_table(rng, int(rng.integers(0, 60)))
    tables = [table]
    for step in range(steps):
        n = len(table)
        kept = np.flatnonzero(rng.random(n) < 0.8)
        added = random_table(rng, int(rng.integers(0, 20)), first_id=100 * (step + 1))
        table = _concat(_rows(table, kept), added)
        table = _rows(table, rng.permutation(len(table)))
        if len(table):
            edit = rng.integers(0, len(table), size=3)
            i, j = rng.integers(0, 3, size=2)
            table.covariances[edit[0], i, j] *= 1.0 + rng.choice([1e-15, 1e-6, 1.0])
            table.last_r[edit[1]] = np.nan
            table.covariances[edit[2], j, i] = np.inf
        tables.append(table)
    _assert_cache_matches(tables)


def _frames_with_maps(rng: np.random.Generator) -> list[FrameOutput]:
    """Frames whose maps evolve as in :func:`_map_sequence`, for two methods."""
    tables, _changed = _map_sequence(rng)
    frames = []
    for i, table in enumerate(tables):
        frame = make_frame(rng, STAMP_NS + i * 33_000_000, methods=("rational", "ekf"))
        methods = [
            MethodFrame(m.method, m.updated, m.batch, m.counts, _rows(table, np.arange(len(table))))
            for m in frame.methods
        ]
        methods[1] = replace(methods[1], map=None if i == 2 else methods[1].map)
        frames.append(replace(frame, methods=methods))
    return frames


def test_writer_map_sequence_equals_the_rosbags_path(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    frames = _frames_with_maps(rng)
    reference = ReferenceWriter()
    expected = [entry for frame in frames for entry in reference.frame(frame)]
    path = tmp_path / "out.mcap"
    with OutputWriter(path, metadata={}) as writer:
        for frame in frames:
            writer.write_frame(frame)
    assert_written_as(path, expected)


def test_cannot_converge_only_reports_rows_that_are_not_converged(
    rng: np.random.Generator,
) -> None:
    """The writer skips the decomposition of the rows :func:`cannot_converge` reports: each
    of them must be not converged by the eigenvalues themselves, including rows within a
    hair of the threshold (either side), elongated along the ray or across it, singular
    and indefinite ones, and non-finite rows (never reported)."""
    n = 4000
    centre = rng.normal(0.0, 3.0, 3)
    positions = centre + rng.normal(0.0, 10.0, (n, 3))
    depth = np.linalg.norm(positions - centre, axis=1)
    ray = (positions - centre) / depth[:, None]
    # sigma along a direction between the ray and a random one, at the threshold times
    # a factor from 1 - 1e-3 to 1 + 1e-3, with relative steps down to 1e-16
    other = rng.normal(size=(n, 3))
    mix = rng.choice([0.0, 1e-6, 0.1, 0.5, 1.0], size=n)[:, None]
    axis = (1.0 - mix) * ray + mix * other
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    factor = 1.0 + rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-16.0, -3.0, n)
    sigma = ellipsoids.CONVERGED_SIGMA_FRACTION * depth * factor
    cov = sigma[:, None, None] ** 2 * axis[:, :, None] * axis[:, None, :]
    small = rng.uniform(0.0, 0.5, (n, 1, 1)) * sigma[:, None, None] ** 2
    cov += small * random_covariances(rng, n) / 4.0  # smaller axes (some near zero)
    cov[::97] -= 1e-3 * sigma[::97, None, None] ** 2 * np.eye(3)  # slightly indefinite
    cov[5] = np.nan
    cov[6, 0, 0] = np.inf
    positions[7] = np.nan
    reported = cannot_converge(positions, cov, centre)
    keep = np.isfinite(cov).all(axis=(1, 2)) & np.isfinite(positions).all(axis=1)
    _, _, sigma_max = ellipsoids.ellipsoid_geometry(cov[keep])
    converged = ellipsoids.converged_mask(positions[keep], sigma_max, centre)
    assert not (reported[keep] & converged).any()
    assert not reported[~keep].any()
    # and it is worth it: most rows not converged are found
    assert np.count_nonzero(reported[keep]) > 0.5 * np.count_nonzero(~converged)
