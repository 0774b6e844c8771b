"""Topic auto-detection: one camera, one pose source; depth images are not cameras."""

from __future__ import annotations

import pytest

from ratkf_cli.errors import MissingInputError
from ratkf_cli.logio.records import TopicInfo
from ratkf_cli.logio.topics import select_topics


def _t(topic: str, msgtype: str, count: int = 10) -> TopicInfo:
    return TopicInfo(topic, msgtype, count, "cdr")


BASE = [
    _t("/camera/camera_info", "sensor_msgs/msg/CameraInfo"),
    _t("/odom", "nav_msgs/msg/Odometry"),
]


def test_a_registered_depth_topic_is_not_taken_for_the_camera() -> None:
    topics = [
        *BASE,
        _t("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage"),
        _t("/camera/depth/image_raw", "sensor_msgs/msg/Image"),
    ]
    chosen = select_topics(topics, "log.mcap")
    assert chosen.image_topic == "/camera/image_raw/compressed"
    assert chosen.camera_info_topic == "/camera/camera_info"
    # asked for by name, the depth topic is still usable
    assert select_topics(
        topics, "log.mcap", camera_topic="/camera/depth/image_raw"
    ).image_topic == ("/camera/depth/image_raw")


def test_two_colour_cameras_need_the_flag() -> None:
    topics = [
        *BASE,
        _t("/left/image_raw", "sensor_msgs/msg/Image"),
        _t("/right/image_raw", "sensor_msgs/msg/Image"),
    ]
    with pytest.raises(MissingInputError, match="several camera image topics.*--camera-topic"):
        select_topics(topics, "log.mcap")


def test_ratkf_output_topics_are_never_candidates() -> None:
    topics = [
        *BASE,
        _t("/camera/image_raw", "sensor_msgs/msg/Image"),
        _t("/ratkf/camera_pose", "geometry_msgs/msg/PoseStamped"),
    ]
    assert select_topics(topics, "out.mcap").pose_topic == "/odom"
