"""Camera models and rigid transforms (numpy, scipy and OpenCV only)."""

from __future__ import annotations

from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.transforms import RigidTransform

__all__ = ["CameraModel", "RigidTransform"]
