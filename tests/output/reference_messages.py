"""The byte-for-byte reference of the CDR encoders: the output messages built as rosbags
message objects, one Python object per row (tests only).

``serialize_cdr`` of each builder's message is what the matching encoder of
:mod:`ratkf_cli.output.cdr` must write (``test_cdr.py``, ``test_write_frame_bytes.py``);
``benchmarks/pipeline.py`` times them against the encoders. They share the package's
conventions, masks, geometry and style, so only the serialisation differs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.records import FrameCounts, LandmarkTable, UpdateBatch
from ratkf_cli.health.verdict import Health
from ratkf_cli.logio.records import StaticTransform
from ratkf_cli.output import style
from ratkf_cli.output.cloud import CLOUD_DTYPE, cloud_rgba
from ratkf_cli.output.conventions import PIXEL_CORNER_OFFSET, header_msg, pose_parts, time_msg
from ratkf_cli.output.diagnostics import diagnostic_statuses, frame_means
from ratkf_cli.output.ellipsoids import ELLIPSOID_SIGMAS, marker_ids
from ratkf_cli.output.finite_rows import finite_landmark_mask, finite_update_mask
from ratkf_cli.output.tf_message import finite_links

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

    from ratkf_cli.geometry.pose import CameraPose


def landmark_array(
    typestore: Typestore,
    stamp_ns: int,
    world_frame: str,
    method: str,
    table: LandmarkTable,
    keep: NDArray[np.bool_] | None = None,
) -> tuple[Any, int]:
    """Build a ``ratkf_msgs/msg/LandmarkArray``.

    Args:
        typestore: the output type store.
        stamp_ns: image stamp (header stamp), ns.
        world_frame: frame of the positions, e.g. ``"odom"`` (header frame_id).
        method: estimation method name.
        table: ``N`` landmarks, positions in ``world_frame`` (m), covariances (m²).
        keep: ``(N,)`` result of :func:`finite_landmark_mask` when already computed.

    Returns:
        ``(message, dropped)``: the landmarks in table order, without the ``dropped`` rows
        that hold a non-finite value.
    """
    types = typestore.types
    landmark_cls: Any = types["ratkf_msgs/msg/Landmark"]
    point_cls: Any = types["geometry_msgs/msg/Point"]
    time_cls: Any = types["builtin_interfaces/msg/Time"]

    if keep is None:
        keep = finite_landmark_mask(table)
    idx = np.flatnonzero(keep)
    n = int(idx.size)
    covariances = np.ascontiguousarray(table.covariances[idx], dtype=np.float64).reshape(n, 9)
    first_sec, first_nsec = np.divmod(np.asarray(table.first_stamp_ns, dtype=np.int64)[idx], 10**9)
    # Python scalars up front: attribute access on numpy scalars is the slow part.
    rows = zip(
        table.ids[idx].tolist(),
        table.positions_xyz[idx].tolist(),
        table.status[idx].tolist(),
        table.sightings[idx].tolist(),
        table.updates[idx].tolist(),
        first_sec.tolist(),
        first_nsec.tolist(),
        table.first_uv[idx].tolist(),
        table.last_r[idx].tolist(),
        table.nis[idx].tolist(),
        strict=True,
    )
    landmarks = [
        landmark_cls(
            id=lid,
            position=point_cls(x=x, y=y, z=z),
            covariance=covariances[i],
            status=status,
            sightings=sightings,
            updates=updates,
            first_stamp=time_cls(sec=sec, nanosec=nsec),
            first_u=u,
            first_v=v,
            last_r=last_r,
            nis=nis,
        )
        for i, (lid, (x, y, z), status, sightings, updates, sec, nsec, (u, v), last_r, nis) in (
            enumerate(rows)
        )
    ]
    msg = types["ratkf_msgs/msg/LandmarkArray"](
        header=header_msg(typestore, stamp_ns, world_frame), method=method, landmarks=landmarks
    )
    return msg, len(table) - n


def frame_diagnostics(
    typestore: Typestore,
    stamp_ns: int,
    camera_frame: str,
    method: str,
    counts: FrameCounts,
    batch: UpdateBatch,
) -> tuple[Any, int]:
    """Build a ``ratkf_msgs/msg/FrameDiagnostics``.

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        camera_frame: optical frame of the image (header frame_id).
        method: estimation method name.
        counts: the image's counts; a non-finite ``mean_nis`` is written as 0 and a
            non-finite ``mean_r`` as 1 (the values of "no update").
        batch: ``M`` updates (innovations in px, depths in m).

    Returns:
        ``(message, dropped)``: ``dropped`` counts the update rows left out for a
        non-finite value plus the means replaced although ``counts.updated > 0``.
    """
    types = typestore.types
    update_cls: Any = types["ratkf_msgs/msg/UpdateDiagnostics"]
    m = len(batch)
    idx = np.flatnonzero(finite_update_mask(batch))
    innovation = np.ascontiguousarray(batch.innovation[idx], dtype=np.float64)
    r_dims = np.ascontiguousarray(batch.r_dims[idx], dtype=np.float64)
    rows = zip(
        batch.landmark_ids[idx].tolist(),
        batch.nis[idx].tolist(),
        batch.r[idx].tolist(),
        batch.depth_before[idx].tolist(),
        batch.depth_after[idx].tolist(),
        batch.sigma_depth[idx].tolist(),
        batch.flags[idx].tolist(),
        strict=True,
    )
    updates = [
        update_cls(
            landmark_id=lid,
            innovation=innovation[i],
            nis=nis,
            r_dims=r_dims[i],
            r=r,
            depth_before=d0,
            depth_after=d1,
            sigma_depth=sd,
            flags=flags,
        )
        for i, (lid, nis, r, d0, d1, sd, flags) in enumerate(rows)
    ]
    mean_nis, mean_r, replaced = frame_means(counts)
    dropped = m - int(idx.size) + replaced
    msg = types["ratkf_msgs/msg/FrameDiagnostics"](
        header=header_msg(typestore, stamp_ns, camera_frame),
        method=method,
        tracked=int(counts.tracked),
        initialized=int(counts.initialized),
        updated=int(counts.updated),
        corrected=int(counts.corrected),
        rejected=int(counts.rejected),
        diverged_total=int(counts.diverged_total),
        mean_nis=mean_nis,
        mean_r=mean_r,
        updates=updates,
    )
    return msg, dropped


def ellipsoid_markers(
    typestore: Typestore,
    stamp_ns: int,
    world_frame: str,
    method: str,
    table: LandmarkTable,
    keep: NDArray[np.bool_],
    eigenvalues: NDArray[np.float64],
    quat_xyzw: NDArray[np.float64],
) -> Any:
    """Build the ``visualization_msgs/msg/MarkerArray`` of 3σ covariance ellipsoids.

    (Over 80 lines: one flat construction of every field of a ``Marker``, as rosbags needs.)

    The first marker is a ``DELETEALL`` (namespace ``method``) so ellipsoids of earlier
    maps vanish; then one ``SPHERE`` per kept landmark (the writer keeps the converged ones,
    :func:`converged_mask`; the others are faded points of the cloud): namespace ``method``, id
    :func:`marker_ids`, centre = position, orientation = eigenvector rotation, scale =
    diameters ``2·3·√λ`` (m) along the rotated x, y, z axes, colour by status (tracked
    green, lost grey, diverged red, any other value magenta), lifetime 0 (forever).

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        world_frame: frame of the markers.
        method: estimation method name (marker namespace).
        table: ``N`` landmarks.
        keep: ``(N,)`` rows to draw.
        eigenvalues: ``(N, 3)`` covariance eigenvalues, m² (from :func:`ellipsoid_geometry`).
        quat_xyzw: ``(N, 4)`` eigenvector rotations.

    Returns:
        The message (``1 + keep.sum()`` markers).
    """
    types = typestore.types
    marker_cls: Any = types["visualization_msgs/msg/Marker"]
    pose_cls: Any = types["geometry_msgs/msg/Pose"]
    point_cls: Any = types["geometry_msgs/msg/Point"]
    quat_cls: Any = types["geometry_msgs/msg/Quaternion"]
    vector_cls: Any = types["geometry_msgs/msg/Vector3"]
    rgba_cls: Any = types["std_msgs/msg/ColorRGBA"]
    header = header_msg(typestore, stamp_ns, world_frame)
    # Sub-messages every marker shares; the serialiser only reads them.
    lifetime = types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)
    texture = types["sensor_msgs/msg/CompressedImage"](
        header=header, format="", data=np.zeros(0, dtype=np.uint8)
    )
    mesh_file = types["visualization_msgs/msg/MeshFile"](
        filename="", data=np.zeros(0, dtype=np.uint8)
    )
    colours = {
        status: rgba_cls(r=r, g=g, b=b, a=a) for status, (r, g, b, a) in style.STATUS_RGBA.items()
    }
    unknown_colour = rgba_cls(*style.UNKNOWN_STATUS_RGBA)
    empty_pose = pose_cls(
        position=point_cls(x=0.0, y=0.0, z=0.0), orientation=quat_cls(x=0.0, y=0.0, z=0.0, w=1.0)
    )

    def marker(marker_id: int, type_: int, action: int, pose: Any, scale: Any, color: Any) -> Any:
        return marker_cls(
            header=header,
            ns=method,
            id=marker_id,
            type=type_,
            action=action,
            pose=pose,
            scale=scale,
            color=color,
            lifetime=lifetime,
            frame_locked=False,
            points=[],
            colors=[],
            texture_resource="",
            texture=texture,
            uv_coordinates=[],
            text="",
            mesh_resource="",
            mesh_file=mesh_file,
            mesh_use_embedded_materials=False,
        )

    markers = [
        marker(
            0,
            marker_cls.SPHERE,
            marker_cls.DELETEALL,
            empty_pose,
            vector_cls(x=0.0, y=0.0, z=0.0),
            unknown_colour,
        )
    ]
    idx = np.flatnonzero(keep)
    scale = (2.0 * ELLIPSOID_SIGMAS) * np.sqrt(eigenvalues[idx])
    rows = zip(
        marker_ids(table.ids[idx]).tolist(),
        table.positions_xyz[idx].tolist(),
        quat_xyzw[idx].tolist(),
        scale.tolist(),
        table.status[idx].tolist(),
        strict=True,
    )
    markers.extend(
        marker(
            mid,
            marker_cls.SPHERE,
            marker_cls.ADD,
            pose_cls(
                position=point_cls(x=px, y=py, z=pz),
                orientation=quat_cls(x=qx, y=qy, z=qz, w=qw),
            ),
            vector_cls(x=sx, y=sy, z=sz),
            colours.get(status, unknown_colour),
        )
        for mid, (px, py, pz), (qx, qy, qz, qw), (sx, sy, sz), status in rows
    )
    return types["visualization_msgs/msg/MarkerArray"](markers=markers)


def tail_polylines(
    raw_px: NDArray[np.float64], tails_px: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Each track's tail, thinned to at most three points, as line segments.

    A track's tail is its finite tail pixels (oldest → newest) then its current pixel
    (unless equal to the last of them); of its ``L`` points, the first, the middle
    (``(L − 1) // 2``) and the last are kept, so a tail of ``L ≥ 3`` points becomes two
    segments, of 2 points one, of fewer none.

    Args:
        raw_px: ``(M, 2)`` current pixels (finite), as drawn.
        tails_px: ``(M, K, 2)`` tail pixels, as drawn, NaN or inf where absent.

    Returns:
        ``(segments, per_track)``: ``(S, 2, 2)`` segment end points (``S`` = total) and
        ``(M,)`` segment count of each track, tracks in order.
    """
    m = raw_px.shape[0]
    segments: list[list[list[float]]] = []
    per_track = np.zeros(m, dtype=np.int64)
    for i in range(m):
        end = raw_px[i].tolist()
        finite = np.isfinite(tails_px[i]).all(axis=1)
        strip = tails_px[i][finite].tolist()
        if not strip or strip[-1] != end:
            strip.append(end)
        n = len(strip)
        if n < 2:
            continue
        picks = [strip[0], strip[(n - 1) // 2], strip[-1]] if n >= 3 else strip
        for a, b in zip(picks, picks[1:], strict=False):
            segments.append([a, b])
        per_track[i] = len(picks) - 1
    return np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2), per_track


def track_annotations(
    typestore: Typestore,
    stamp_ns: int,
    ids: NDArray[np.uint64],
    raw_px: NDArray[np.float32],
    tails_px: NDArray[np.float32],
    is_new: NDArray[np.bool_],
) -> tuple[Any, int]:
    """Build the ``foxglove_msgs/msg/ImageAnnotations`` of the tracked features.

    Three ``PointsAnnotation`` elements, compact (no per-point colours; about 50 bytes a
    track): a ``POINTS`` of the current pixels of the tracks seen before (green), a
    ``POINTS`` of the tracks born at this image (yellow), and one ``LINE_LIST`` of every
    tail (light blue), thinned to its first, middle and last points (:func:`tail_polylines`:
    the direction and bend of the recent motion at a fraction of the bytes). Every
    annotation's ``timestamp`` is the image stamp, which is how Foxglove pairs it with the
    image. Coordinates are shifted by +0.5 px (OpenCV centre → Foxglove corner origin).

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        ids: ``(M,)`` track ids (only their count is used).
        raw_px: ``(M, 2)`` current raw (distorted) pixels ``u, v``.
        tails_px: ``(M, K, 2)`` recent raw pixels, oldest → newest, NaN-padded at the start;
            a last entry equal to ``raw_px`` is not repeated.
        is_new: ``(M,)`` tracks born at this image.

    Returns:
        ``(message, dropped)``: ``dropped`` counts tracks without a finite current pixel.
    """
    types = typestore.types
    points_cls: Any = types["foxglove_msgs/msg/PointsAnnotation"]
    point2_cls: Any = types["foxglove_msgs/msg/Point2"]
    color_cls: Any = types["foxglove_msgs/msg/Color"]
    m = int(np.asarray(ids).shape[0])
    raw = np.asarray(raw_px, dtype=np.float64).reshape(m, 2)
    tails = np.asarray(tails_px, dtype=np.float64).reshape(m, -1, 2) if m else np.zeros((0, 0, 2))
    new = np.asarray(is_new, dtype=bool).reshape(m)
    stamp = time_msg(typestore, stamp_ns)
    clear = color_cls(r=0.0, g=0.0, b=0.0, a=0.0)

    keep = np.isfinite(raw).all(axis=1)
    current = raw[keep] + PIXEL_CORNER_OFFSET
    segments, _ = tail_polylines(current, tails[keep] + PIXEL_CORNER_OFFSET)

    def annotation(type_: int, xy: NDArray[np.float64], rgba: tuple[float, ...], px: float) -> Any:
        colour = color_cls(*rgba)
        return points_cls(
            timestamp=stamp,
            type=type_,
            points=[point2_cls(x=x, y=y) for x, y in xy.reshape(-1, 2).tolist()],
            outline_color=colour,
            outline_colors=[],
            fill_color=colour if type_ == points_cls.POINTS else clear,
            thickness=px,
        )

    annotations = [
        annotation(
            points_cls.POINTS, current[~new[keep]], style.TRACK_OLD_RGBA, style.TRACK_POINT_PX
        ),
        annotation(
            points_cls.POINTS, current[new[keep]], style.TRACK_NEW_RGBA, style.TRACK_POINT_PX
        ),
        annotation(points_cls.LINE_LIST, segments, style.TAIL_RGBA, style.TAIL_THICKNESS_PX),
    ]
    msg = types["foxglove_msgs/msg/ImageAnnotations"](circles=[], points=annotations, texts=[])
    return msg, m - int(keep.sum())


def camera_pose_stamped(
    typestore: Typestore, stamp_ns: int, world_frame: str, pose: CameraPose
) -> Any | None:
    """Build the ``geometry_msgs/msg/PoseStamped`` of the camera optical frame in
    ``world_frame`` (``pose``: ``rotation_wc`` camera → world, ``center_w`` m), or ``None``
    when the pose holds a non-finite value."""
    parts = pose_parts(pose)
    if parts is None:
        return None
    (x, y, z), (qx, qy, qz, qw) = parts
    types = typestore.types
    return types["geometry_msgs/msg/PoseStamped"](
        header=header_msg(typestore, stamp_ns, world_frame),
        pose=types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )


def tf_message(
    typestore: Typestore, stamp_ns: int, world_frame: str, camera_frame: str, pose: CameraPose
) -> Any | None:
    """Build the ``tf2_msgs/msg/TFMessage`` ``world_frame → camera_frame`` (one transform:
    translation ``pose.center_w`` m, rotation ``pose.rotation_wc``), or ``None`` when the
    pose holds a non-finite value."""
    parts = pose_parts(pose)
    if parts is None:
        return None
    (x, y, z), (qx, qy, qz, qw) = parts
    types = typestore.types
    transform = types["geometry_msgs/msg/TransformStamped"](
        header=header_msg(typestore, stamp_ns, world_frame),
        child_frame_id=camera_frame,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
            rotation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )
    return types["tf2_msgs/msg/TFMessage"](transforms=[transform])


def diagnostics_array(
    typestore: Typestore,
    stamp_ns: int,
    image_topic: str,
    entries: Sequence[tuple[str, FrameCounts, int, int]],
    skipped: Mapping[str, int] | None = None,
    health: Mapping[str, Health] | None = None,
) -> Any:
    """Build the ``diagnostic_msgs/msg/DiagnosticArray`` of one image: header frame_id
    empty, the statuses of ``diagnostic_statuses`` (same arguments but the type store and
    stamp, ns)."""
    types = typestore.types
    status_cls: Any = types["diagnostic_msgs/msg/DiagnosticStatus"]
    kv_cls: Any = types["diagnostic_msgs/msg/KeyValue"]
    statuses = [
        status_cls(
            level=level,
            name=name,
            message=message,
            hardware_id=hardware_id,
            values=[kv_cls(key=k, value=v) for k, v in values],
        )
        for level, name, message, hardware_id, values in diagnostic_statuses(
            image_topic, entries, skipped, health
        )
    ]
    return types["diagnostic_msgs/msg/DiagnosticArray"](
        header=header_msg(typestore, stamp_ns, ""), status=statuses
    )


def tf_links_message(typestore: Typestore, stamp_ns: int, links: Sequence[StaticTransform]) -> Any:
    """Build a ``tf2_msgs/msg/TFMessage`` with one ``TransformStamped`` per link.

    Args:
        typestore: the output type store.
        stamp_ns: header stamp of every transform, ns.
        links: ``parent <- child`` links (translation ``(3,)`` m, ``quat_xyzw`` ``(4,)``);
            non-finite ones are left out.
    """
    types = typestore.types
    transforms = []
    for lk in finite_links(links):
        x, y, z = (float(v) for v in lk.translation)
        qx, qy, qz, qw = (float(v) for v in lk.quat_xyzw)
        transforms.append(
            types["geometry_msgs/msg/TransformStamped"](
                header=header_msg(typestore, stamp_ns, lk.parent),
                child_frame_id=lk.child,
                transform=types["geometry_msgs/msg/Transform"](
                    translation=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
                    rotation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                ),
            )
        )
    return types["tf2_msgs/msg/TFMessage"](transforms=transforms)


def cloud(
    typestore: Typestore,
    stamp_ns: int,
    world_frame: str,
    table: LandmarkTable,
    keep: NDArray[np.bool_],
    sigma_max: NDArray[np.float64],
    converged: NDArray[np.bool_] | None = None,
) -> tuple[Any, int]:
    """Build the ``sensor_msgs/msg/PointCloud2`` of a map (layout :data:`CLOUD_DTYPE`).

    Args:
        typestore: the output type store.
        stamp_ns: image stamp, ns.
        world_frame: frame of the points.
        table: ``N`` landmarks.
        keep: ``(N,)`` rows to consider (finite, from :func:`finite_landmark_mask`).
        sigma_max: ``(N,)`` square root of the largest covariance eigenvalue, m (only the
            ``keep`` rows are read).
        converged: ``(N,)`` rows drawn opaque (:func:`converged_mask`); the others are
            faded. ``None``: all opaque.

    Returns:
        ``(message, dropped)``: an unorganised cloud (height 1) of the kept rows whose
        values are also finite in float32; ``is_dense`` is therefore always true.
    """
    types = typestore.types
    field_cls: Any = types["sensor_msgs/msg/PointField"]
    with np.errstate(over="ignore", invalid="ignore"):  # overflow to inf is detected below
        positions32 = table.positions_xyz.astype(np.float32)
        sigma32 = np.where(keep, sigma_max, 0.0).astype(np.float32)
    keep32 = keep & np.isfinite(positions32).all(axis=1) & np.isfinite(sigma32)
    idx = np.flatnonzero(keep32)
    points = np.zeros(idx.size, dtype=CLOUD_DTYPE)
    points["x"] = positions32[idx, 0]
    points["y"] = positions32[idx, 1]
    points["z"] = positions32[idx, 2]
    points["id"] = np.asarray(table.ids, dtype=np.uint64)[idx].astype(np.uint32)
    points["sigma"] = sigma32[idx]
    points["status"] = table.status[idx]
    points["rgba"] = cloud_rgba(
        table.status[idx], np.ones(idx.size, dtype=bool) if converged is None else converged[idx]
    )
    fields = [
        field_cls(name=name, offset=offset, datatype=datatype, count=1)
        for name, offset, datatype in (
            ("x", 0, field_cls.FLOAT32),
            ("y", 4, field_cls.FLOAT32),
            ("z", 8, field_cls.FLOAT32),
            ("id", 12, field_cls.UINT32),
            ("sigma", 16, field_cls.FLOAT32),
            ("status", 20, field_cls.UINT8),
            ("rgba", 24, field_cls.UINT32),
        )
    ]
    msg = types["sensor_msgs/msg/PointCloud2"](
        header=header_msg(typestore, stamp_ns, world_frame),
        height=1,
        width=int(idx.size),
        fields=fields,
        is_bigendian=False,
        point_step=CLOUD_DTYPE.itemsize,
        row_step=CLOUD_DTYPE.itemsize * int(idx.size),
        data=points.view(np.uint8).reshape(-1),
        is_dense=True,
    )
    return msg, int(keep.sum()) - int(idx.size)
