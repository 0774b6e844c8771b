"""Ground-truth sources for landmark scoring: each gives every landmark's true world point.

A landmark is identified by its first sighting: the image stamp and the raw (distorted) pixel
``(first_u, first_v)`` at which the track was born. The true point is the scene point that
pixel sees. Three sources:

- **scene** (:func:`scene_truth`): the ``<log>.truth.json`` of ``ratkf simulate``. The ray of
  the first raw pixel through the *true* camera pose is cast against the scene rectangles
  (:meth:`ratkf_cli.simulate.SceneTruth.true_points`). Camera pose: ``"true"``.
- **depth** (:func:`depth_truth`): a depth image topic of a log (RGB-D, REP 118: ``16UC1``
  millimetres or ``32FC1`` metres, depth along the optical axis, 0 or NaN = no return),
  registered to the camera (same pixel grid and CameraInfo) unless the depth topic has its
  own CameraInfo in its namespace, which must then share the camera's optical frame. The
  depth at the first raw pixel (nearest pixel by default; bilinear on request, used only when
  all four neighbours are valid) times the unit-depth ray of that pixel (undistorted with the
  camera's CameraInfo) is placed in the world with the *run's* camera pose at the first stamp
  (``/ratkf/camera_pose``). Camera pose: ``"run"``: the truth is exact relative to the first
  camera, so the odometry error at the first sighting is not counted as landmark error (the
  filter cannot see it), while pose errors at later sightings are. This is the only choice on
  real data (no true pose exists) and it makes the depth truth agree with the scene truth to
  the odometry noise at one image (5 mm / 0.1° on the bundled corridor, about 0.2 % of depth).
- **points** (:func:`points_truth`): a CSV or JSON file of known world points, matched to each
  landmark by the smallest distance to its first viewing ray (run's camera pose, the camera
  model of the output's copied CameraInfo or of the run's input log), within
  ``match_radius_m``. Camera pose: ``"run"``.

Landmarks without truth are not scored; the reason is kept per landmark (:data:`REASONS`).

**Depth edges** (scene and depth truths): a track starts at a corner, and the corner
detector locates it from a 7×7 block (``EDGE_RADIUS_PX`` = 3 px around the first pixel).
When that block holds two surfaces at different depths (two horizontally or vertically
adjacent pixels whose depths differ by more than ``EDGE_JUMP`` = 10 % of the nearer), the
corner is an occlusion junction: it slides along the edge as the camera moves, the tracker
may follow either surface, and the ray cast of its centre pixel is not its true point.
Such a landmark has no truth (reason ``depth_edge``). The points truth has no depth around
a pixel and applies no such test.

One module per source (``scene.py``, ``depth.py``, ``points.py``; TUM RGB-D folders in
:mod:`ratkf_cli.evaluation.tum_truth`), the types they share in ``common.py`` and the
camera model of a log in ``camera.py``.
"""

from __future__ import annotations

from ratkf_cli.evaluation.truth.camera import camera_model_from_log
from ratkf_cli.evaluation.truth.common import (
    EDGE_JUMP,
    EDGE_RADIUS_PX,
    REASONS,
    Sightings,
    TruthPoints,
)
from ratkf_cli.evaluation.truth.depth import DEPTH_ENCODINGS, depth_truth
from ratkf_cli.evaluation.truth.points import load_points_file, points_truth
from ratkf_cli.evaluation.truth.scene import scene_truth

__all__ = [
    "DEPTH_ENCODINGS",
    "EDGE_JUMP",
    "EDGE_RADIUS_PX",
    "REASONS",
    "Sightings",
    "TruthPoints",
    "camera_model_from_log",
    "depth_truth",
    "load_points_file",
    "points_truth",
    "scene_truth",
]
