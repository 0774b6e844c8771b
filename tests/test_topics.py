"""ratkf_cli.topics: the output's topic and status names, spelled once."""

from __future__ import annotations

import pytest

from ratkf_cli import topics


def test_method_topics_name_every_leaf() -> None:
    named = {
        topics.landmarks_topic: "landmarks",
        topics.diagnostics_topic: "diagnostics",
        topics.map_topic: "map",
        topics.retired_topic: "retired",
        topics.cloud_topic: "cloud",
        topics.map_cloud_topic: "map_cloud",
        topics.ellipsoids_topic: "ellipsoids",
    }
    assert sorted(named.values()) == sorted(topics.METHOD_LEAVES)
    for function, leaf in named.items():
        topic = function("idp-rational")
        assert topic == f"/ratkf/idp-rational/{leaf}"
        assert topics.split_method_topic(topic) == ("idp-rational", leaf)
        assert topics.is_output_topic(topic)


@pytest.mark.parametrize("method", ["", "a b", "x/y", "ü", "-leading-dash"])
def test_a_method_that_cannot_name_a_topic(method: str) -> None:
    with pytest.raises(ValueError, match="cannot name"):
        topics.map_topic(method)


def test_an_unknown_leaf_is_a_programming_error() -> None:
    with pytest.raises(ValueError, match="leaf"):
        topics.method_topic("rational", "mapp")


def test_the_shared_topics_are_not_method_topics() -> None:
    for topic in (topics.TRACKS_TOPIC, topics.CAMERA_POSE_TOPIC):
        assert topics.is_output_topic(topic)
        assert topics.split_method_topic(topic) is None
    for topic in (topics.TF_TOPIC, topics.TF_STATIC_TOPIC, topics.DIAGNOSTICS_TOPIC, "/ratkfx/a"):
        assert not topics.is_output_topic(topic)
        assert topics.split_method_topic(topic) is None
    assert topics.is_output_topic("/ratkf")


def test_status_names_round_trip() -> None:
    assert topics.status_method(topics.method_status_name("ukf")) == "ukf"
    assert topics.status_method(topics.INPUT_STATUS_NAME) is None
    assert topics.status_method("other/ukf") is None
