"""The reused work arrays of the filter kernels: shape, reuse, cache-line alignment."""

from __future__ import annotations

import numpy as np
import pytest

from ratkf_cli.estimation.scratch import ALIGNMENT, Rows, chunks, scratch


@pytest.mark.parametrize("m", [1, 7, 300, 511, 512, 513, 1000, 10_003, 16_384])
@pytest.mark.parametrize("dtype", [np.float64, np.bool_, np.uint8])
def test_rows_start_on_cache_lines_when_long(m: int, dtype: type) -> None:
    a = scratch(f"test-align-{m}", 5, m, dtype)
    assert a.shape == (5, m) and a.dtype == np.dtype(dtype)
    assert a.ctypes.data % ALIGNMENT == 0
    for row in a:
        assert row.flags.c_contiguous
    if m * a.itemsize >= 4096:  # padded: every row on a line
        assert all(row.ctypes.data % ALIGNMENT == 0 for row in a)
    else:  # packed: one contiguous block
        assert a.flags.c_contiguous


def test_same_key_reuses_the_buffer_and_rows_do_not_overlap() -> None:
    a = scratch("test-reuse", 4, 10_003)
    a[:] = np.arange(4)[:, None]
    assert np.array_equal(a[:, -1], [0, 1, 2, 3])  # padding does not alias a row
    b = scratch("test-reuse", 2, 10_003)
    assert np.shares_memory(a, b)
    assert not np.shares_memory(scratch("test-other", 2, 10_003), a)


@pytest.mark.parametrize("m", [300, 10_003])
def test_leading_axis_splits_as_a_view(m: int) -> None:
    a = scratch("test-split", 12, m)
    j = a.reshape(2, 6, m)
    j[1, 5] = 7.0
    assert np.all(a[11] == 7.0)
    long_rows = scratch("test-merge", 6, 2 * m)
    assert np.shares_memory(long_rows.reshape(6, 2, m).reshape(6, 2 * m), long_rows)


def test_rows_hand_out_freed_rows_first() -> None:
    rows = Rows(scratch("test-rows", 3, 600))
    r0, r1 = rows(), rows()
    rows.free(r0)
    assert rows() is r0
    assert not np.shares_memory(rows(), r1)


def test_chunks_cover_the_batch() -> None:
    assert chunks(0) == [slice(0, 0)]
    covered = np.concatenate([np.arange(s.start, s.stop) for s in chunks(40_000)])
    assert np.array_equal(covered, np.arange(40_000))
