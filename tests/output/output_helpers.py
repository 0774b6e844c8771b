"""Seeded random inputs for the output tests (records, poses, tracks, frames)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ratkf_cli.estimation.records import (
    FLAG_CORRECTED,
    FLAG_GATED,
    STATUS_DIVERGED,
    STATUS_LOST,
    STATUS_TRACKED,
    FrameCounts,
    LandmarkTable,
    UpdateBatch,
)
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.output import FrameOutput, MethodFrame, TrackOverlay

STAMP_NS = 1_700_000_000_123_456_789


def random_covariances(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    """``(n, 3, 3)`` random SPD covariances with spread-out scales, m²."""
    axes = Rotation.random(n, random_state=rng).as_matrix()
    sigmas = rng.uniform(0.01, 2.0, size=(n, 3))
    return np.einsum("nij,nj,nkj->nik", axes, sigmas**2, axes)


def random_table(rng: np.random.Generator, n: int, first_id: int = 0) -> LandmarkTable:
    """``n`` random landmarks (every status present when ``n >= 3``)."""
    status = rng.choice(
        np.array([STATUS_TRACKED, STATUS_LOST, STATUS_DIVERGED], dtype=np.uint8), size=n
    )
    status[:3] = np.array([STATUS_TRACKED, STATUS_LOST, STATUS_DIVERGED])[: min(n, 3)]
    return LandmarkTable(
        ids=np.arange(first_id, first_id + n, dtype=np.uint64) * np.uint64(7),
        positions_xyz=rng.normal(0.0, 10.0, size=(n, 3)),
        covariances=random_covariances(rng, n),
        status=status,
        sightings=rng.integers(1, 100, size=n).astype(np.uint32),
        updates=rng.integers(0, 100, size=n).astype(np.uint32),
        first_stamp_ns=rng.integers(1_600_000_000 * 10**9, STAMP_NS, size=n).astype(np.int64),
        first_uv=rng.uniform(0.0, 640.0, size=(n, 2)).astype(np.float32),
        last_r=rng.uniform(0.1, 1.0, size=n),
        nis=rng.exponential(2.0, size=n),
    )


def random_batch(rng: np.random.Generator, ids: NDArray[np.uint64]) -> UpdateBatch:
    """Random updates of the landmarks ``ids``."""
    m = ids.shape[0]
    return UpdateBatch(
        landmark_ids=ids.copy(),
        innovation=rng.normal(0.0, 2.0, size=(m, 2)),
        nis=rng.exponential(2.0, size=m),
        r_dims=rng.uniform(0.2, 1.0, size=(m, 2)),
        r=rng.uniform(0.2, 1.0, size=m),
        depth_before=rng.uniform(1.0, 20.0, size=m),
        depth_after=rng.uniform(1.0, 20.0, size=m),
        sigma_depth=rng.uniform(0.01, 3.0, size=m),
        flags=rng.choice(np.array([0, FLAG_CORRECTED, FLAG_GATED], dtype=np.uint8), size=m),
    )


def random_pose(rng: np.random.Generator, stamp_ns: int) -> CameraPose:
    """A random camera pose."""
    return CameraPose(
        stamp_ns=stamp_ns,
        rotation_wc=Rotation.random(random_state=rng).as_matrix(),
        center_w=rng.normal(0.0, 5.0, size=3),
        covariance=None,
        pivot_w=np.zeros(3),
    )


def random_tracks(rng: np.random.Generator, m: int, k: int = 5) -> TrackOverlay:
    """``m`` tracks with tails of up to ``k`` points (NaN-padded at the start)."""
    raw = rng.uniform(0.0, 640.0, size=(m, 2)).astype(np.float32)
    tails = (raw[:, None, :] + rng.normal(0.0, 3.0, size=(m, k, 2))).astype(np.float32)
    lengths = rng.integers(0, k + 1, size=m)
    for i, length in enumerate(lengths):
        tails[i, : k - length] = np.nan
    return TrackOverlay(
        ids=np.arange(m, dtype=np.uint64),
        raw_px=raw,
        tails_px=tails,
        is_new=lengths == 0,
    )


def counts_for(batch: UpdateBatch, table: LandmarkTable) -> FrameCounts:
    """Counts consistent with ``batch`` and ``table``."""
    return FrameCounts(
        tracked=len(table),
        initialized=3,
        updated=len(batch),
        corrected=int(np.count_nonzero(batch.flags & FLAG_CORRECTED)),
        rejected=int(np.count_nonzero(batch.flags & FLAG_GATED)),
        diverged_total=int(np.count_nonzero(table.status == STATUS_DIVERGED)),
        mean_nis=float(batch.nis.mean()) if len(batch) else float("nan"),
        mean_r=float(batch.r.mean()) if len(batch) else float("nan"),
    )


def make_frame(
    rng: np.random.Generator,
    stamp_ns: int = STAMP_NS,
    methods: tuple[str, ...] = ("rational", "ekf"),
    n_map: int = 50,
    n_updated: int = 10,
    with_map: bool = True,
) -> FrameOutput:
    """A random frame for ``methods``."""
    results = []
    for method in methods:
        table = random_table(rng, n_map)
        updated = LandmarkTable(
            *(getattr(table, f)[:n_updated] for f in LandmarkTable.__dataclass_fields__)
        )
        batch = random_batch(rng, updated.ids)
        results.append(
            MethodFrame(
                method=method,
                updated=updated,
                batch=batch,
                counts=counts_for(batch, table),
                map=table if with_map else None,
                retired=table if with_map else None,
                cloud=table if with_map else None,
                ellipsoids=table if with_map else None,
            )
        )
    return FrameOutput(
        stamp_ns=stamp_ns,
        world_frame="odom",
        camera_frame="camera_optical_frame",
        image_topic="/camera/image_raw",
        pose=random_pose(rng, stamp_ns),
        tracks=random_tracks(rng, 20),
        methods=results,
    )


def reference_ellipsoid_geometry(
    covariances: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The plain ellipsoid geometry: numpy eigh, LU determinant, scipy's validated
    ``Rotation.from_matrix`` (what :func:`ellipsoids.ellipsoid_geometry` must equal bit for bit)."""
    cov = np.asarray(covariances, dtype=np.float64)
    if cov.shape[0] == 0:
        return np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0)
    sym = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    eigenvalues, vectors = np.linalg.eigh(sym)
    eigenvalues = np.clip(eigenvalues, 0.0, None)
    flip = np.linalg.det(vectors) < 0.0
    vectors[flip, :, 2] *= -1.0
    return eigenvalues, Rotation.from_matrix(vectors).as_quat(), np.sqrt(eigenvalues[:, 2])
