"""Cloud points made once and coloured later have the bytes of cloud_points made at once;
``map_cloud`` from the spooled retired points equals a cloud of all its landmarks."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from output_helpers import STAMP_NS, make_frame, random_table

from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.output import OutputWriter
from ratkf_cli.output.cloud import cloud_cdr, cloud_points
from ratkf_cli.output.cloud_rows import CloudSpool, cloud_rows
from ratkf_cli.output.ellipsoids import converged_mask
from ratkf_cli.output.finite_rows import finite_landmark_mask


def _with_bad_rows(table: LandmarkTable) -> LandmarkTable:
    """Rows not finite in float64 (NaN), in float32 only (1e39) and a converged one."""
    table.positions_xyz[1, 0] = np.nan
    table.positions_xyz[4, 2] = 1e39
    table.covariances[6] = np.eye(3) * 1e-8
    return table


def _reference(table: LandmarkTable, centre: np.ndarray) -> tuple[bytes, int]:
    """The points as the writer made them before: everything at once for one camera."""
    keep = finite_landmark_mask(table)
    sigma = np.zeros(len(table))
    cov = table.covariances[keep]
    sigma[keep] = np.sqrt(
        np.clip(np.linalg.eigvalsh(0.5 * (cov + cov.transpose(0, 2, 1)))[:, 2], 0, None)
    )
    converged = keep & converged_mask(table.positions_xyz, sigma, centre)
    data, dropped = cloud_points(table, keep, sigma, converged)
    return data.tobytes(), dropped + int(np.count_nonzero(~keep))


def test_rows_coloured_later_and_spooled_give_the_same_bytes(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    table = _with_bad_rows(random_table(rng, 40))
    rows = cloud_rows(table)
    spool = CloudSpool(tmp_path)
    spool.append(cloud_rows(random_table(rng, 0)))
    spool.append(rows)
    (back,) = list(spool.parts(1000))
    for centre in (np.zeros(3), table.positions_xyz[6] + 0.01, rng.normal(0, 5, 3)):
        expected, dropped = _reference(table, centre)
        assert rows.data(centre).tobytes() == expected
        assert back.data(centre).tobytes() == expected
        assert rows.dropped == dropped == spool.dropped == 2
    assert len(list(spool.parts(7))) == 6  # 38 points in parts of at most 7
    spool.close()
    spool.close()
    assert not list(tmp_path.iterdir())


def test_map_cloud_holds_every_retired_landmark_then_the_active_ones(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    out = tmp_path / "out.mcap"
    retired_tables = []
    with OutputWriter(out, metadata={}) as writer:
        for k in range(3):
            frame = make_frame(rng, stamp_ns=STAMP_NS + k, methods=("rational",), n_map=12)
            retired = _with_bad_rows(random_table(rng, 9 + k, first_id=100 * k))
            (mf,) = frame.methods
            # the last image's cloud holds the active landmarks too (as in ratkf run)
            cloud = retired if k < 2 else random_table(rng, 5)
            frame = dataclasses.replace(
                frame, methods=[dataclasses.replace(mf, retired=retired, cloud=cloud)]
            )
            writer.write_frame(frame)
            retired_tables.append(retired)
        active = random_table(rng, 6, first_id=1000)
        centre = frame.pose.center_w
        writer.write_map_cloud(frame.stamp_ns, "odom", "rational", active, centre)
    with out.open("rb") as f:
        (message,) = [m for _, _, m in make_reader(f).iter_messages(["/ratkf/rational/map_cloud"])]
    parts = [_reference(t, centre)[0] for t in [*retired_tables, active]]
    points = np.frombuffer(b"".join(parts), dtype=np.uint8)
    assert message.data == cloud_cdr(frame.stamp_ns, "odom", points)
    assert not [p for p in tmp_path.iterdir() if p.name != "out.mcap"]  # spools deleted
