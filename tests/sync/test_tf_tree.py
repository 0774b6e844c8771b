from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ratkf_cli.errors import SyncError
from ratkf_cli.logio.records import StaticTransform
from ratkf_cli.sync.tf_tree import StaticTfTree


def _link(parent: str, child: str, xyz: list[float], rotvec: list[float]) -> StaticTransform:
    q = Rotation.from_rotvec(rotvec).as_quat()
    return StaticTransform(parent, child, np.array(xyz, dtype=float), q)


def test_chain_of_three_links_composes_in_order() -> None:
    tree = StaticTfTree()
    links = [
        _link("base_link", "mast", [0.1, 0.0, 0.5], [0.0, 0.0, 0.3]),
        _link("mast", "camera_link", [0.0, 0.2, 0.1], [0.1, 0.0, 0.0]),
        _link("camera_link", "camera_optical", [0.0, 0.0, 0.0], [0.0, -0.2, 0.4]),
    ]
    for link in links:
        tree.add(link)
    p = np.array([0.3, -0.2, 2.0])
    expected = p
    for link in reversed(links):
        expected = Rotation.from_quat(link.quat_xyzw).apply(expected) + link.translation
    tf = tree.lookup("base_link", "camera_optical")
    np.testing.assert_allclose(tf.apply(p), expected, atol=1e-12)
    back = tree.lookup("camera_optical", "base_link")
    np.testing.assert_allclose(back.apply(expected), p, atol=1e-12)


def test_sibling_frames_are_reached_through_the_parent() -> None:
    tree = StaticTfTree()
    tree.add(_link("base", "a", [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
    tree.add(_link("base", "b", [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]))
    np.testing.assert_allclose(tree.lookup("a", "b").translation, [-1.0, 1.0, 0.0])


def test_unconnected_frames_name_both_and_the_flag() -> None:
    tree = StaticTfTree()
    tree.add(_link("base", "a", [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
    tree.add(_link("x", "y", [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
    with pytest.raises(SyncError, match=r"'base' to 'y'.*--extrinsics"):
        tree.lookup("base", "y")
    with pytest.raises(SyncError, match="frames known"):
        tree.lookup("base", "nowhere")
