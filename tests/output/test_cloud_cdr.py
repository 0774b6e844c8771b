"""The cloud encoder writes the bytes of rosbags' serialize_cdr of the reference cloud."""

from __future__ import annotations

import numpy as np
import pytest
from output_helpers import STAMP_NS, random_table
from reference_messages import cloud

from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.output import output_typestore
from ratkf_cli.output.cloud import cloud_cdr, cloud_points
from ratkf_cli.output.conventions import StampRangeError

TS = output_typestore()


@pytest.mark.parametrize("n", [0, 1, 2, 7, 50])
@pytest.mark.parametrize("frame", ["", "m", "map", "odom", "world_frame/x", "é"])
def test_cloud_bytes_equal_serialize_cdr(n: int, frame: str) -> None:
    rng = np.random.default_rng(n * 31 + len(frame))
    table = random_table(rng, n)
    keep = rng.random(n) < 0.8
    sigma = rng.uniform(0.0, 2.0, n)
    converged = rng.random(n) < 0.5
    if n >= 7:  # values that are finite in float64 but not in float32
        table.positions_xyz[3, 1] = 1e39
        sigma[4] = 1e300
        keep[3] = keep[4] = True
    for conv in (converged, None):
        msg, dropped = cloud(TS, STAMP_NS, frame, table, keep, sigma, conv)
        data, got_dropped = cloud_points(table, keep, sigma, conv)
        assert got_dropped == dropped
        assert data.tobytes() == bytes(msg.data)
        expected = bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
        assert cloud_cdr(STAMP_NS, frame, data) == expected
    if n >= 7:
        assert dropped == 2


def test_two_parts_make_one_cloud() -> None:
    rng = np.random.default_rng(3)
    table = random_table(rng, 20)
    keep = np.ones(20, dtype=bool)
    sigma = rng.uniform(0.0, 2.0, 20)
    whole, _ = cloud_points(table, keep, sigma)
    first, _ = cloud_points(_rows(table, slice(0, 8)), keep[:8], sigma[:8])
    second, _ = cloud_points(_rows(table, slice(8, 20)), keep[8:], sigma[8:])
    assert cloud_cdr(STAMP_NS, "map", np.concatenate([first, second])) == cloud_cdr(
        STAMP_NS, "map", whole
    )


def _rows(table: LandmarkTable, rows: slice) -> LandmarkTable:
    return LandmarkTable(*(getattr(table, f)[rows] for f in LandmarkTable.__slots__))


def test_cloud_stamp_out_of_range() -> None:
    with pytest.raises(StampRangeError):
        cloud_cdr(-1, "map", np.zeros(0, dtype=np.uint8))
