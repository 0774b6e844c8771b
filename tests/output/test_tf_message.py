"""The output /tf encoder (issue 17): bytes equal rosbags' serialisation of the builder."""

from __future__ import annotations

import numpy as np
import reference_messages as refmsgs
from scipy.spatial.transform import Rotation

from ratkf_cli.logio.records import StaticTransform
from ratkf_cli.output.tf_message import tf_links_cdr
from ratkf_cli.output.typestore import output_typestore


def _links(rng: np.random.Generator, names: list[tuple[str, str]]) -> list[StaticTransform]:
    return [
        StaticTransform(p, c, rng.normal(size=3), Rotation.random(random_state=rng).as_quat())
        for p, c in names
    ]


def test_tf_links_cdr_equals_serialize_cdr() -> None:
    store = output_typestore()
    rng = np.random.default_rng(17)
    for names in ([], [("odom", "base_link")], [("w", "b"), ("b", "cám_optical_frame12")]):
        for stamp in (0, 1_700_000_000_123_456_789):
            links = _links(rng, names)
            msg = refmsgs.tf_links_message(store, stamp, links)
            expected = store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage")
            assert tf_links_cdr(stamp, links) == bytes(expected)
            decoded = store.deserialize_cdr(expected, "tf2_msgs/msg/TFMessage")
            assert [(t.header.frame_id, t.child_frame_id) for t in decoded.transforms] == names


def test_non_finite_links_are_left_out() -> None:
    store = output_typestore()
    good, bad = _links(np.random.default_rng(1), [("a", "b"), ("b", "c")])
    bad = StaticTransform("b", "c", np.array([np.nan, 0.0, 0.0]), bad.quat_xyzw)
    msg = refmsgs.tf_links_message(store, 5, [good, bad])
    assert [t.child_frame_id for t in msg.transforms] == ["b"]
    assert tf_links_cdr(5, [good, bad]) == bytes(store.serialize_cdr(msg, msg.__msgtype__))
