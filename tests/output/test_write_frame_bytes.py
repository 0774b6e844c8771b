"""A whole ``write_frame`` writes the bytes of the rosbags path: every message built as a
rosbags object by the builders of ``refmsgs.py`` and serialised with
``serialize_cdr`` (the vectorised and struct encoders of :mod:`ratkf_cli.output.cdr` are
only a faster way to the same bytes)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import reference_messages as refmsgs
from mcap.reader import make_reader
from output_helpers import STAMP_NS, make_frame, reference_ellipsoid_geometry

from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.logio.records import StaticTransform
from ratkf_cli.output import FrameOutput, OutputWriter, ellipsoids, finite_rows, output_typestore

TS = output_typestore()


class ReferenceWriter:
    """``OutputWriter._build_frame`` on the rosbags path, with its running counts."""

    def __init__(self) -> None:
        self.dropped: dict[str, int] = {}
        self.landmarks_total: dict[str, int] = {}

    def _count(self, topic: str, n: int) -> None:
        if n:
            self.dropped[topic] = self.dropped.get(topic, 0) + n

    def frame(self, frame: FrameOutput) -> list[tuple[str, bytes]]:
        def cdr(msg: object, msgtype: str) -> bytes:
            return bytes(TS.serialize_cdr(msg, msgtype))

        stamp, world = frame.stamp_ns, frame.world_frame
        out: list[tuple[str, bytes]] = []
        pose = refmsgs.camera_pose_stamped(TS, stamp, world, frame.pose)
        tf = refmsgs.tf_message(TS, stamp, world, frame.camera_frame, frame.pose)
        if pose is None or tf is None:
            self._count("/ratkf/camera_pose", 1)
            self._count("/tf", 1)
        else:
            if frame.tf is None:
                out.append(("/tf", cdr(tf, "tf2_msgs/msg/TFMessage")))
            out.append(("/ratkf/camera_pose", cdr(pose, "geometry_msgs/msg/PoseStamped")))
        if frame.tf:
            links = refmsgs.tf_links_message(TS, stamp, frame.tf)
            self._count("/tf", len(frame.tf) - len(links.transforms))
            if links.transforms:
                out.append(("/tf", cdr(links, "tf2_msgs/msg/TFMessage")))
        t = frame.tracks
        msg, n = refmsgs.track_annotations(TS, stamp, t.ids, t.raw_px, t.tails_px, t.is_new)
        self._count("/ratkf/tracks", n)
        out.append(("/ratkf/tracks", cdr(msg, "foxglove_msgs/msg/ImageAnnotations")))
        entries = []
        for result in frame.methods:
            m = result.method
            topics = {leaf: f"/ratkf/{m}/{leaf}" for leaf in ("landmarks", "diagnostics")}
            msg, n = refmsgs.landmark_array(TS, stamp, world, m, result.updated)
            self._count(topics["landmarks"], n)
            out.append((topics["landmarks"], cdr(msg, "ratkf_msgs/msg/LandmarkArray")))
            msg, n = refmsgs.frame_diagnostics(
                TS, stamp, frame.camera_frame, m, result.counts, result.batch
            )
            self._count(topics["diagnostics"], n)
            out.append((topics["diagnostics"], cdr(msg, "ratkf_msgs/msg/FrameDiagnostics")))
            for leaf in ("retired", "cloud", "ellipsoids", "map"):
                topics[leaf] = f"/ratkf/{m}/{leaf}"
            if result.retired is not None and len(result.retired):
                keep = finite_rows.finite_landmark_mask(result.retired)
                msg, n = refmsgs.landmark_array(TS, stamp, world, m, result.retired, keep)
                self._count(topics["retired"], n)
                out.append((topics["retired"], cdr(msg, "ratkf_msgs/msg/LandmarkArray")))
            if result.cloud is not None and len(result.cloud):
                table = result.cloud
                keep = finite_rows.finite_landmark_mask(table)
                sigma_max = np.zeros(len(table))
                idx = np.flatnonzero(keep)
                cov = table.covariances[idx]
                sigma_max[idx] = np.sqrt(
                    np.clip(np.linalg.eigvalsh(0.5 * (cov + cov.transpose(0, 2, 1)))[:, 2], 0, None)
                )
                converged = keep & ellipsoids.converged_mask(
                    table.positions_xyz, sigma_max, frame.pose.center_w
                )
                cloud, cloud_dropped = refmsgs.cloud(
                    TS, stamp, world, table, keep, sigma_max, converged
                )
                self._count(topics["cloud"], int((~keep).sum()) + cloud_dropped)
                out.append((topics["cloud"], cdr(cloud, "sensor_msgs/msg/PointCloud2")))
            if result.ellipsoids is not None:
                table = result.ellipsoids
                keep = finite_rows.finite_landmark_mask(table)
                self._count(topics["ellipsoids"], int((~keep).sum()))
                eigenvalues, quat, sigma_max = _geometry(table, keep)
                # converged: largest sigma at most 2 % of the distance from the camera
                distance = np.linalg.norm(table.positions_xyz - frame.pose.center_w, axis=1)
                with np.errstate(invalid="ignore"):
                    keep &= sigma_max <= ellipsoids.CONVERGED_SIGMA_FRACTION * distance
                markers = refmsgs.ellipsoid_markers(
                    TS, stamp, world, m, table, keep, eigenvalues, quat
                )
                out.append(
                    (topics["ellipsoids"], cdr(markers, "visualization_msgs/msg/MarkerArray"))
                )
            if result.map is not None:
                keep = finite_rows.finite_landmark_mask(result.map)
                msg, n = refmsgs.landmark_array(TS, stamp, world, m, result.map, keep)
                self._count(topics["map"], n)
                out.append((topics["map"], cdr(msg, "ratkf_msgs/msg/LandmarkArray")))
            total = self.landmarks_total.get(m, 0) + int(result.counts.initialized)
            if result.map is not None:
                total = max(total, len(result.map))
            total = max(total, int(result.counts.diverged_total))
            self.landmarks_total[m] = total
            method_dropped = sum(
                self.dropped.get(f"/ratkf/{m}/{leaf}", 0)
                for leaf in ("landmarks", "diagnostics", "map", "retired", "cloud", "ellipsoids")
            )
            entries.append((m, result.counts, total, method_dropped))
        msg = refmsgs.diagnostics_array(TS, stamp, frame.image_topic, entries, frame.skipped)
        out.append(("/diagnostics", cdr(msg, "diagnostic_msgs/msg/DiagnosticArray")))
        return out


def _geometry(table: LandmarkTable, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference ellipsoid geometry of the kept rows (others: zero, identity, zero)."""
    eigenvalues = np.zeros((len(table), 3))
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(table), 1))
    sigma_max = np.zeros(len(table))
    idx = np.flatnonzero(keep)
    eigenvalues[idx], quat[idx], sigma_max[idx] = reference_ellipsoid_geometry(
        table.covariances[idx]
    )
    return eigenvalues, quat, sigma_max


def _frames(rng: np.random.Generator) -> list[FrameOutput]:
    methods = ("rational", "idp-rational")
    first = make_frame(rng, STAMP_NS, methods=methods, n_map=300, n_updated=120)
    second = make_frame(rng, STAMP_NS + 33_000_000, methods=methods, with_map=False)
    second.pose.center_w[1] = np.nan  # no /tf, no /ratkf/camera_pose
    second.methods[0].updated.positions_xyz[3, 0] = np.inf
    second.methods[1].batch.r[2] = np.nan
    second.tracks.raw_px[4] = np.nan
    third = replace(
        make_frame(rng, STAMP_NS + 66_000_000, methods=methods, n_map=77, n_updated=31),
        world_frame="map_é",  # UTF-8, another string length
        camera_frame="cam",
        skipped={"pose_gap": 2, "bad_image": 1},
        tf=[  # the planner's links (sync/tf_output.py): a pose and a non-finite mount
            StaticTransform("map_é", "base", rng.normal(size=3), np.array([0.0, 0.0, 0.6, 0.8])),
            StaticTransform("base", "cam", np.array([np.nan, 0, 0]), np.array([0, 0, 0, 1.0])),
        ],
    )
    third.methods[1].map.covariances[5] = np.diag([0.01, 0.01, 4.0])  # repeated eigenvalues
    third.methods[1].map.covariances[6] = np.eye(3)
    third.methods[1].map.nis[7] = -np.inf
    # a flat initial ellipsoid along a ray, as the filters create them
    third.methods[0].map.covariances[:10] = np.diag([1e-6, 1e-6, 25.0])
    return [first, second, third]


def assert_written_as(path: Path, expected: list[tuple[str, bytes]]) -> None:
    """The MCAP at ``path`` holds exactly ``expected`` ``(topic, CDR bytes)``, in order."""
    with path.open("rb") as f:
        written = [
            (channel.topic, bytes(message.data))
            for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False)
        ]
    assert [topic for topic, _ in written] == [topic for topic, _ in expected]
    for (topic, data), (_, reference_data) in zip(written, expected, strict=True):
        assert data == reference_data, topic


def test_write_frame_equals_the_rosbags_path(tmp_path: Path, rng: np.random.Generator) -> None:
    frames = _frames(rng)
    reference = ReferenceWriter()
    expected = [entry for frame in frames for entry in reference.frame(frame)]
    path = tmp_path / "out.mcap"
    with OutputWriter(path, metadata={"input": "in.bag"}) as writer:
        for frame in frames:
            writer.write_frame(frame)
        assert writer.nonfinite_dropped == reference.dropped
    assert_written_as(path, expected)
