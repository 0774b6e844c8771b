"""The vectorised CDR encoders equal rosbags' serialize_cdr of the reference builders."""

from __future__ import annotations

import numpy as np
import pytest
import reference_messages as refmsgs
from hypothesis import given, settings
from hypothesis import strategies as st
from output_helpers import STAMP_NS, random_batch, random_pose, random_table, random_tracks

from ratkf_cli.estimation.records import FrameCounts, LandmarkTable, UpdateBatch
from ratkf_cli.output import cdr, conventions, ellipsoids, finite_rows, output_typestore

TS = output_typestore()

# frame ids and method names of every length mod 8 (the padding after a string differs)
NAMES = st.text(alphabet="abcxyz_/-0", min_size=0, max_size=17)
METHOD_NAMES = st.text(alphabet="abcxyz_-0", min_size=1, max_size=13)
STAMPS = st.integers(min_value=0, max_value=conventions.MAX_STAMP_NS - 1)
# strings whose UTF-8 length differs from their length in characters
TEXTS = st.text(alphabet="abcxyz_/-0 é%", min_size=0, max_size=17)


def _reference(msg: object, msgtype: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, msgtype))


def _with_non_finite(rng: np.random.Generator, table: LandmarkTable) -> LandmarkTable:
    n = len(table)
    if n < 4:
        return table
    positions, cov, uv = table.positions_xyz.copy(), table.covariances.copy(), table.first_uv.copy()
    nis = table.nis.copy()
    positions[rng.integers(n), rng.integers(3)] = np.nan
    cov[rng.integers(n), 1, 2] = np.inf
    uv[rng.integers(n), 0] = np.nan
    nis[rng.integers(n)] = -np.inf
    return LandmarkTable(
        ids=table.ids,
        positions_xyz=positions,
        covariances=cov,
        status=table.status,
        sightings=table.sightings,
        updates=table.updates,
        first_stamp_ns=table.first_stamp_ns,
        first_uv=uv,
        last_r=table.last_r,
        nis=nis,
    )


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 40),
    seed=st.integers(0, 2**32 - 1),
    frame=NAMES,
    method=METHOD_NAMES,
    stamp=STAMPS,
    non_finite=st.booleans(),
)
def test_landmark_array(
    n: int, seed: int, frame: str, method: str, stamp: int, non_finite: bool
) -> None:
    rng = np.random.default_rng(seed)
    table = random_table(rng, n, first_id=int(rng.integers(0, 2**40)))
    if non_finite:
        table = _with_non_finite(rng, table)
    expected, dropped = refmsgs.landmark_array(TS, stamp, frame, method, table)
    data, fast_dropped = cdr.landmark_array_cdr(TS, stamp, frame, method, table)
    assert data == _reference(expected, "ratkf_msgs/msg/LandmarkArray")
    assert fast_dropped == dropped


@settings(max_examples=60, deadline=None)
@given(
    m=st.integers(0, 40),
    seed=st.integers(0, 2**32 - 1),
    frame=NAMES,
    method=METHOD_NAMES,
    stamp=STAMPS,
    non_finite=st.booleans(),
    nan_means=st.booleans(),
)
def test_frame_diagnostics(
    m: int, seed: int, frame: str, method: str, stamp: int, non_finite: bool, nan_means: bool
) -> None:
    rng = np.random.default_rng(seed)
    batch = random_batch(rng, rng.integers(0, 2**63, size=m).astype(np.uint64))
    if non_finite and m:
        batch.innovation[rng.integers(m), 1] = np.nan
        batch.depth_after[rng.integers(m)] = np.inf
    counts = FrameCounts(
        tracked=int(rng.integers(0, 2**31)),
        initialized=3,
        updated=m,
        corrected=1,
        rejected=2,
        diverged_total=7,
        mean_nis=float("nan") if nan_means else 1.5,
        mean_r=float("inf") if nan_means else 0.75,
    )
    expected, dropped = refmsgs.frame_diagnostics(TS, stamp, frame, method, counts, batch)
    data, fast_dropped = cdr.frame_diagnostics_cdr(TS, stamp, frame, method, counts, batch)
    assert data == _reference(expected, "ratkf_msgs/msg/FrameDiagnostics")
    assert fast_dropped == dropped


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 30),
    seed=st.integers(0, 2**32 - 1),
    frame=NAMES,
    method=METHOD_NAMES,
    stamp=STAMPS,
)
def test_ellipsoid_markers(n: int, seed: int, frame: str, method: str, stamp: int) -> None:
    rng = np.random.default_rng(seed)
    table = random_table(rng, n, first_id=int(rng.integers(0, 2**40)))
    if n:
        table.status[rng.integers(n)] = 9  # an unknown status: magenta
    keep = rng.random(n) < 0.8
    eigenvalues, quat_xyzw, _ = ellipsoids.ellipsoid_geometry(table.covariances)
    expected = refmsgs.ellipsoid_markers(
        TS, stamp, frame, method, table, keep, eigenvalues, quat_xyzw
    )
    data = cdr.ellipsoid_markers_cdr(TS, stamp, frame, method, table, keep, eigenvalues, quat_xyzw)
    assert data == _reference(expected, "visualization_msgs/msg/MarkerArray")


@settings(max_examples=60, deadline=None)
@given(
    m=st.integers(0, 30),
    k=st.integers(0, 6),
    seed=st.integers(0, 2**32 - 1),
    stamp=STAMPS,
    repeat_end=st.booleans(),
    holes=st.booleans(),
)
def test_track_annotations(
    m: int, k: int, seed: int, stamp: int, repeat_end: bool, holes: bool
) -> None:
    rng = np.random.default_rng(seed)
    tracks = random_tracks(rng, m, k)
    raw, tails, is_new = tracks.raw_px.copy(), tracks.tails_px.copy(), tracks.is_new.copy()
    if holes:  # finite entries anywhere in a tail, not only at its end (other trackers)
        tails[rng.random(tails.shape[:2]) < 0.3] = np.nan
    if m:
        raw[rng.integers(m)] = np.nan  # dropped
        tails[rng.integers(m), :, 0] = np.inf
        if repeat_end and k:  # a tail whose last entry is the current pixel
            tails[: m // 2, -1] = raw[: m // 2]
    expected, dropped = refmsgs.track_annotations(TS, stamp, tracks.ids, raw, tails, is_new)
    data, fast_dropped = cdr.track_annotations_cdr(TS, stamp, tracks.ids, raw, tails, is_new)
    assert data == _reference(expected, "foxglove_msgs/msg/ImageAnnotations")
    assert fast_dropped == dropped


def test_track_annotations_compare_after_the_pixel_offset() -> None:
    """``2⁵³ − 1`` and ``2⁵³`` differ but both round to ``2⁵³`` once 0.5 px is added: the
    builder compares the shifted pixels, so the end is not repeated; float64 input, big
    values and a lone finite tail entry in the middle of NaNs too."""
    raw = np.array([[2.0**53, 7.0], [3.0, 4.0], [1e300, -1e300]])
    tails = np.full((3, 4, 2), np.nan)
    tails[0, -1] = (2.0**53 - 1.0, 7.0)
    tails[1, 1] = (3.0, 4.0)  # equal to the current pixel: one point, no tail
    tails[2, 0] = (1e300, 1e300)
    tails[2, 2] = (-np.inf, 1.0)
    ids = np.arange(3, dtype=np.uint64)
    is_new = np.array([False, True, False])
    expected, dropped = refmsgs.track_annotations(TS, STAMP_NS, ids, raw, tails, is_new)
    data, fast_dropped = cdr.track_annotations_cdr(TS, STAMP_NS, ids, raw, tails, is_new)
    assert data == _reference(expected, "foxglove_msgs/msg/ImageAnnotations")
    assert fast_dropped == dropped == 0
    # old tracks 0 and 2, new track 1, one tail segment (track 2)
    assert [len(a.points) for a in expected.points] == [2, 1, 2]


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    world=TEXTS,
    camera=TEXTS,
    stamp=STAMPS,
    bad=st.sampled_from(["none", "center_nan", "center_inf", "rotation_nan", "skewed"]),
)
def test_pose_messages(seed: int, world: str, camera: str, stamp: int, bad: str) -> None:
    rng = np.random.default_rng(seed)
    pose = random_pose(rng, stamp)
    if bad == "center_nan":
        pose.center_w[rng.integers(3)] = np.nan
    elif bad == "center_inf":
        pose.center_w[rng.integers(3)] = -np.inf
    elif bad == "rotation_nan":
        pose.rotation_wc[rng.integers(3), rng.integers(3)] = np.nan
    elif bad == "skewed":  # not orthonormal: scipy's nearest rotation, same as the builder
        pose.rotation_wc[0, 1] += 1e-3
    stamped = refmsgs.camera_pose_stamped(TS, stamp, world, pose)
    tf = refmsgs.tf_message(TS, stamp, world, camera, pose)
    fast = cdr.pose_messages_cdr(stamp, world, camera, pose)
    if bad.startswith(("center", "rotation")):
        assert stamped is None and tf is None and fast is None
        return
    assert fast is not None
    assert fast[0] == _reference(stamped, "geometry_msgs/msg/PoseStamped")
    assert fast[1] == _reference(tf, "tf2_msgs/msg/TFMessage")


def test_pose_messages_stamp_range(rng: np.random.Generator) -> None:
    pose = random_pose(rng, 0)
    with pytest.raises(conventions.StampRangeError):
        cdr.pose_messages_cdr(conventions.MAX_STAMP_NS, "odom", "cam", pose)
    with pytest.raises(conventions.StampRangeError):
        cdr.pose_messages_cdr(-1, "odom", "cam", pose)


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    methods=st.lists(METHOD_NAMES, min_size=0, max_size=3),
    image_topic=TEXTS,
    stamp=STAMPS,
    skipped=st.none() | st.dictionaries(TEXTS, st.integers(0, 2**40), max_size=5),
    nan_means=st.booleans(),
)
def test_diagnostics_array(
    seed: int,
    methods: list[str],
    image_topic: str,
    stamp: int,
    skipped: dict[str, int] | None,
    nan_means: bool,
) -> None:
    rng = np.random.default_rng(seed)
    entries = []
    for method in methods:
        total = int(rng.integers(0, 2000))
        counts = FrameCounts(
            tracked=int(rng.integers(0, 400)),
            initialized=int(rng.integers(0, 50)),
            updated=int(rng.integers(0, 400)),
            corrected=int(rng.integers(0, 400)),
            rejected=int(rng.integers(0, 10)),
            diverged_total=int(rng.integers(0, total + 1)),
            mean_nis=float("nan") if nan_means else float(rng.exponential(2.0)),
            mean_r=float("-inf") if nan_means else float(rng.uniform(0.1, 1.0)),
        )
        entries.append((method, counts, total, int(rng.integers(0, 100))))
    expected = refmsgs.diagnostics_array(TS, stamp, image_topic, entries, skipped)
    data = cdr.diagnostics_array_cdr(stamp, image_topic, entries, skipped)
    assert data == _reference(expected, "diagnostic_msgs/msg/DiagnosticArray")


def _reference_landmark_mask(table: LandmarkTable) -> np.ndarray:
    n = len(table)
    return (
        np.isfinite(table.positions_xyz).all(axis=1)
        & np.isfinite(table.covariances.reshape(n, 9)).all(axis=1)
        & np.isfinite(table.first_uv).all(axis=1)
        & np.isfinite(table.last_r)
        & np.isfinite(table.nis)
    )


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 20),
    seed=st.integers(0, 2**32 - 1),
    bad=st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -3e38]),
    field=st.sampled_from(["positions_xyz", "covariances", "first_uv", "last_r", "nis"]),
    both_signs=st.booleans(),
)
def test_finite_masks_fast_path(
    n: int, seed: int, bad: float, field: str, both_signs: bool
) -> None:
    """The all-finite shortcut (a finite sum) never changes a mask: huge finite values whose
    sum overflows, +inf and -inf whose sum is NaN, float32 fields."""
    rng = np.random.default_rng(seed)
    table = random_table(rng, n)
    if n:
        with np.errstate(over="ignore"):
            column = getattr(table, field).reshape(n, -1)
            column[rng.integers(n), rng.integers(column.shape[1])] = bad
            if both_signs:
                column[rng.integers(n), rng.integers(column.shape[1])] = -bad
    np.testing.assert_array_equal(
        finite_rows.finite_landmark_mask(table), _reference_landmark_mask(table)
    )
    batch = random_batch(rng, table.ids)
    if n:
        batch.innovation[rng.integers(n), 0] = bad
        if both_signs:
            batch.sigma_depth[rng.integers(n)] = -bad
    reference = (
        np.isfinite(batch.innovation).all(axis=1)
        & np.isfinite(batch.nis)
        & np.isfinite(batch.r_dims).all(axis=1)
        & np.isfinite(batch.r)
        & np.isfinite(batch.depth_before)
        & np.isfinite(batch.depth_after)
        & np.isfinite(batch.sigma_depth)
    )
    np.testing.assert_array_equal(finite_rows.finite_update_mask(batch), reference)


def test_large_map_every_alignment_phase(rng: np.random.Generator) -> None:
    """Frame ids of lengths 0-8 put the first element at every offset mod 8."""
    table = random_table(rng, 1001)
    eigenvalues, quat_xyzw, _ = ellipsoids.ellipsoid_geometry(table.covariances)
    keep = np.ones(len(table), dtype=bool)
    for length in range(9):
        frame = "w" * length
        msg, _ = refmsgs.landmark_array(TS, STAMP_NS, frame, "rational", table)
        data, _ = cdr.landmark_array_cdr(TS, STAMP_NS, frame, "rational", table)
        assert data == _reference(msg, "ratkf_msgs/msg/LandmarkArray")
        markers = refmsgs.ellipsoid_markers(
            TS, STAMP_NS, frame, "idp-rational", table, keep, eigenvalues, quat_xyzw
        )
        data = cdr.ellipsoid_markers_cdr(
            TS, STAMP_NS, frame, "idp-rational", table, keep, eigenvalues, quat_xyzw
        )
        assert data == _reference(markers, "visualization_msgs/msg/MarkerArray")


def test_decodes_back_with_rosbags(rng: np.random.Generator) -> None:
    table = random_table(rng, 17)
    data, _ = cdr.landmark_array_cdr(TS, STAMP_NS, "odom", "ekf", table)
    msg = TS.deserialize_cdr(data, "ratkf_msgs/msg/LandmarkArray")
    assert [lm.id for lm in msg.landmarks] == table.ids.tolist()
    np.testing.assert_array_equal(
        np.array([lm.covariance for lm in msg.landmarks]), table.covariances.reshape(17, 9)
    )


def test_mismatched_batch_is_a_programming_error(rng: np.random.Generator) -> None:
    batch = random_batch(rng, np.arange(5, dtype=np.uint64))
    bad = UpdateBatch(
        **{**{f: getattr(batch, f) for f in UpdateBatch.__dataclass_fields__}, "nis": batch.nis[:3]}
    )
    counts = FrameCounts(5, 0, 5, 0, 0, 0, 1.0, 1.0)
    with pytest.raises(ValueError, match="UpdateBatch.nis"):
        cdr.frame_diagnostics_cdr(TS, STAMP_NS, "cam", "ekf", counts, bad)
