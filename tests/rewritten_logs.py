"""A simulated log rewritten with other pose sources: Odometry turned into a dynamic
``/tf`` and a ``PoseStamped`` (issues 3 and 17), topics dropped."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.typesys import Stores, get_typestore

from ratkf_cli.logio import open_log

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
TF_TYPE = "tf2_msgs/msg/TFMessage"


def rewrite_log(
    src: Path,
    dst: Path,
    *,
    odom: bool,
    tf: bool,
    pose_stamped: bool,
    tf_static: bool,
    camera_info: bool = True,
) -> Path:
    """Copy the simulated ``src`` into the rosbag2 directory ``dst`` (messages as stored).

    Args:
        odom: keep ``/odom`` (``nav_msgs/Odometry``, ``odom <- base_link``).
        tf: add a dynamic ``/tf`` holding ``odom -> base_link`` (the odometry pose).
        pose_stamped: add ``/pose`` (``PoseStamped`` of the odometry, no child frame).
        tf_static: keep ``/tf_static`` (``base_link -> camera_link -> camera_optical_frame``).
        camera_info: keep ``/camera/camera_info``.
    """
    dropped = {
        "/odom": not odom,
        "/tf_static": not tf_static,
        "/camera/camera_info": not camera_info,
    }
    with open_log(src) as log, Bag2Writer(dst, version=9) as writer:
        conns = {}
        for t in log.topics():
            if not dropped.get(t.topic, False):
                conns[t.topic] = writer.add_connection(t.topic, t.msgtype, typestore=STORE)
        if tf:
            conns["/tf"] = writer.add_connection("/tf", TF_TYPE, typestore=STORE)
        if pose_stamped:
            conns["/pose"] = writer.add_connection(
                "/pose", "geometry_msgs/msg/PoseStamped", typestore=STORE
            )
        for raw in log.messages():
            if raw.topic in conns:
                writer.write(conns[raw.topic], raw.log_time_ns, raw.data)
            if raw.topic != "/odom":
                continue
            msg: Any = STORE.deserialize_cdr(raw.data, raw.msgtype)
            p = msg.pose.pose
            if tf:
                transform = T["geometry_msgs/msg/TransformStamped"](
                    header=msg.header,
                    child_frame_id=msg.child_frame_id,
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=T["geometry_msgs/msg/Vector3"](
                            x=p.position.x, y=p.position.y, z=p.position.z
                        ),
                        rotation=p.orientation,
                    ),
                )
                out = T[TF_TYPE](transforms=[transform])
                writer.write(conns["/tf"], raw.log_time_ns, STORE.serialize_cdr(out, TF_TYPE))
            if pose_stamped:
                out = T["geometry_msgs/msg/PoseStamped"](header=msg.header, pose=p)
                writer.write(
                    conns["/pose"], raw.log_time_ns, STORE.serialize_cdr(out, out.__msgtype__)
                )
    return dst
