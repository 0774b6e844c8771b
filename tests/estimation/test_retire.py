"""Retiring landmarks (``LandmarkFilterBank.retire``) frees their rows without changing any
estimate: a bank that retires each track when it ends holds, for every landmark, the bits
a bank that keeps every landmark (``mark_lost``) holds."""

from __future__ import annotations

import numpy as np
import pytest
from estimation_helpers import K_VGA, make_pose, project

from ratkf_cli.estimation import METHODS, FilterParams, make_filter
from ratkf_cli.estimation.records import STATUS_LOST, LandmarkTable


def _rows(table: LandmarkTable, ids: np.ndarray) -> LandmarkTable:
    rows = np.searchsorted(table.ids, ids)
    return LandmarkTable(*(getattr(table, f)[rows] for f in LandmarkTable.__slots__))


def _assert_equal(a: LandmarkTable, b: LandmarkTable) -> None:
    for f in LandmarkTable.__slots__:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


@pytest.mark.parametrize("method", METHODS)
def test_retired_banks_hold_the_bits_of_a_bank_that_keeps_everything(method: str) -> None:
    rng = np.random.default_rng(7)
    params = FilterParams(init_depth_m=4.0, init_depth_sigma_m=2.0, pf_particles=64)
    keeper, retirer = make_filter(method, params), make_filter(method, params)
    points = rng.uniform([-4, -3, 5], [40, 3, 12], size=(400, 3))
    ends = rng.integers(3, 30, size=400)  # track i lives from image i // 10 to ends[i] later
    starts = np.arange(400) // 10
    retired: list[LandmarkTable] = []
    for k in range(60):
        pose = make_pose(np.eye(3), np.array([0.5 * k, 0.0, 0.0]), stamp_ns=k * 10**8)
        alive = (starts <= k) & (k < starts + ends)
        lost = np.flatnonzero((k == starts + ends) & (starts <= k)).astype(np.uint64)
        seen = np.flatnonzero(alive)
        ids = seen.astype(np.uint64)
        px = project(points[seen], K_VGA, pose) + rng.normal(0, 0.5, size=(seen.size, 2))
        new = starts[seen] == k
        keeper.mark_lost(lost)
        retired.append(retirer.retire(lost))
        for bank in (keeper, retirer):
            bank.update(ids[~new], px[~new], K_VGA, pose)
            bank.initialize(ids[new], px[new], px[new], K_VGA, pose)
        assert retirer.diverged_total == keeper.diverged_total
    everything = keeper.table()
    gone = [t for t in retired if len(t)]
    gone_ids = np.concatenate([t.ids for t in gone])
    assert np.unique(gone_ids).size == gone_ids.size  # each landmark retired once
    for t in gone:
        assert (t.status != 0).all()  # none left TRACKED
        _assert_equal(t, _rows(everything, t.ids))
    held = retirer.table()
    _assert_equal(held, _rows(everything, held.ids))
    assert len(held) + gone_ids.size == len(everything) == retirer.created_total
    assert len(retirer) == len(held) < 150  # only the live tracks are held
    assert (everything.status[np.isin(everything.ids, gone_ids)] != 0).all()
    assert STATUS_LOST in everything.status
    # a retired id is unknown to the bank from then on
    assert len(retirer.retire(gone_ids)) == 0
    with pytest.raises(KeyError):
        retirer.table(gone_ids[:1])
