"""Relate the camera stream to the pose stream: pose interpolation and extrinsics."""

from __future__ import annotations

from ratkf_cli.sync.poses import PoseBuffer, PoseLookup
from ratkf_cli.sync.tf_chain import TfChainPoses
from ratkf_cli.sync.tf_tree import StaticTfTree

__all__ = ["PoseBuffer", "PoseLookup", "StaticTfTree", "TfChainPoses"]
