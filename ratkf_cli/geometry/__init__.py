"""Camera models, camera poses and rigid transforms (numpy, scipy and OpenCV only)."""

from __future__ import annotations

from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.geometry.transforms import RigidTransform

__all__ = ["CameraModel", "CameraPose", "RigidTransform"]
