"""Relate the camera stream to the pose stream: pose interpolation and extrinsics.

:class:`ImageSync` is the stage of a run: it takes the CameraInfo, pose, ``/tf`` and
image messages and hands on each image with its camera pose, in stamp order.
"""

from __future__ import annotations

from ratkf_cli.sync.images import ImageSync, SyncedImage
from ratkf_cli.sync.poses import PoseBuffer, PoseLookup
from ratkf_cli.sync.tf_chain import TfChainPoses
from ratkf_cli.sync.tf_tree import StaticTfTree

__all__ = ["ImageSync", "PoseBuffer", "PoseLookup", "StaticTfTree", "SyncedImage", "TfChainPoses"]
