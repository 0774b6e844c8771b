"""Variants of a simulated log for the health checks: other pose sources, shifted stamps.

Each variant is a rosbag2 directory written with rosbags from a simulated MCAP, message
for message, so the run reads real files of the kind a user records.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.typesys import Stores, get_typestore

from ratkf_cli.logio import open_log

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types

#: the simulated camera mount: base_link <- camera_optical_frame (x y z qx qy qz qw)
REAL_MOUNT = "0.15 0 1.2 -0.6408564 0.2988362 -0.2988362 0.6408564"
#: a camera taken as mounted like the robot body (a common --extrinsics mistake)
IDENTITY_MOUNT = "0 0 0 0 0 0 1"
#: the real mount turned 180 degrees about the camera's vertical axis (looking backwards)
TURNED_MOUNT = "0.15 0 1.2 0.2988362 0.6408564 -0.6408564 -0.2988362"


def _shifted(msg: Any, shift_ns: int) -> None:
    stamp = msg.header.stamp
    total = stamp.sec * 1_000_000_000 + stamp.nanosec + shift_ns
    stamp.sec, stamp.nanosec = divmod(total, 1_000_000_000)


def rewrite(src: Path, dst: Path, *, pose: str = "odom", camera_shift_s: float = 0.0) -> Path:
    """Copy ``src`` into the rosbag2 directory ``dst``.

    Args:
        src: a simulated log (``/odom``, camera topics, ``/tf_static``).
        dst: the rosbag2 directory to write.
        pose: ``odom`` (kept), ``pose_stamped`` (``/odom`` replaced by a
            ``geometry_msgs/PoseStamped`` ``/pose``: no covariance, no child frame) or ``tf``
            (``/odom`` replaced by dynamic ``/tf`` ``odom -> base_link``).
        camera_shift_s: added to the header stamps (and log times) of the images and
            CameraInfo, s: a camera clock offset against the pose source.
    """
    shift_ns = round(camera_shift_s * 1e9)
    with open_log(src) as log, Bag2Writer(dst, version=9) as writer:
        conns = {}
        for t in log.topics():
            if t.topic == "/odom" and pose != "odom":
                continue
            conns[t.topic] = writer.add_connection(t.topic, t.msgtype, typestore=STORE)
        if pose == "tf":
            conns["/tf"] = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=STORE)
        if pose == "pose_stamped":
            conns["/pose"] = writer.add_connection(
                "/pose", "geometry_msgs/msg/PoseStamped", typestore=STORE
            )
        for raw in log.messages():
            if raw.topic.startswith("/camera/") and shift_ns:
                msg = STORE.deserialize_cdr(raw.data, raw.msgtype)
                _shifted(msg, shift_ns)
                data = STORE.serialize_cdr(msg, raw.msgtype)
                writer.write(conns[raw.topic], raw.log_time_ns + shift_ns, data)
                continue
            if raw.topic in conns:
                writer.write(conns[raw.topic], raw.log_time_ns, raw.data)
            if raw.topic != "/odom" or pose == "odom":
                continue
            odom = STORE.deserialize_cdr(raw.data, raw.msgtype)
            p = odom.pose.pose
            if pose == "tf":
                tf = T["geometry_msgs/msg/TransformStamped"](
                    header=odom.header,
                    child_frame_id=odom.child_frame_id,
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=T["geometry_msgs/msg/Vector3"](
                            x=p.position.x, y=p.position.y, z=p.position.z
                        ),
                        rotation=p.orientation,
                    ),
                )
                out = T["tf2_msgs/msg/TFMessage"](transforms=[tf])
                topic = "/tf"
            else:
                out = T["geometry_msgs/msg/PoseStamped"](header=odom.header, pose=p)
                topic = "/pose"
            writer.write(conns[topic], raw.log_time_ns, STORE.serialize_cdr(out, out.__msgtype__))
    return dst


#: ``(exit code, --json summary, stderr, output MCAP)`` of one run of :data:`CASES`
RunResult = tuple[int, dict[str, Any], str, Path]

#: the corridor's landmarks are about 2 m away (median of the converged depths)
SCENE_DEPTH_M = 2.0

#: run name -> (log name, extra flags of ``ratkf run``)
CASES: dict[str, tuple[str, tuple[str, ...]]] = {
    "corridor": ("corridor", ("--fail-on", "warn")),
    "pose_stamped": ("pose_stamped", ()),
    "tf": ("tf", ("--pose-tf", "odom:base_link", "--fail-on", "warn")),
    "bag": ("bag", ("--fail-on", "warn")),
    "rational_polynomial": ("rational_polynomial", ("--fail-on", "warn")),
    "equidistant": ("equidistant", ("--fail-on", "warn")),
    "identity_mount": ("corridor", ("--extrinsics", IDENTITY_MOUNT, "--fail-on", "warn")),
    "turned_mount": ("corridor", ("--extrinsics", TURNED_MOUNT, "--fail-on", "warn")),
    "pose_sigma_too_small": ("corridor", ("--pose-sigma", "0.00005 0.001")),
    "shifted_0.3s": ("shifted", ()),
    "ekf_init_depth_20x": (
        "corridor",
        ("--method", "ekf", "--init-depth", str(20 * SCENE_DEPTH_M)),
    ),
}
#: the correctly set-up logs
CORRECT = ("corridor", "pose_stamped", "tf", "bag", "rational_polynomial", "equidistant")
