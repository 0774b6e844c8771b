"""Truth for ``ratkf eval`` from a TUM RGB-D folder: its depth images.

A TUM folder read as a log (:mod:`ratkf_cli.logio.tum_folder`) carries ``depth/`` as the
``16UC1`` topic ``/camera/depth/image``, registered to the colour image, so the depth truth
(:func:`ratkf_cli.evaluation.truth.depth_truth`) applies with two TUM specifics: the depth
and colour images are not taken at the same instant (the Kinect streams are not
synchronised), so a depth image within :data:`TUM_MAX_DT_S` of a first sighting is used,
TUM's own association tolerance (``associate.py``) unless ``--truth-max-dt`` says
otherwise; and a folder whose name names no freiburg camera has no CameraInfo, so the
run's camera (the output's copied CameraInfo, or the run's ``--intrinsics`` file) is used.
A folder without ``depth.txt`` has no truth for eval: say so.

The ground-truth poses of the folder are the run's poses already (the run's pose
source); they score the landmarks offline through a multi-view triangulation
(:mod:`ratkf_cli.evaluation.triangulation`, ``benchmarks/tum_sequence.py``).
"""

from __future__ import annotations

from pathlib import Path

from ratkf_cli.evaluation.errors import TruthSourceError
from ratkf_cli.evaluation.output_log import RunOutput
from ratkf_cli.evaluation.truth import (
    EDGE_JUMP,
    EDGE_RADIUS_PX,
    Sightings,
    TruthPoints,
    depth_truth,
)
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.logio.tum_folder import is_tum_folder, tum_calibration_for

__all__ = ["TUM_MAX_DT_S", "is_tum_folder", "tum_depth_truth"]

#: Largest gap between a first sighting and its depth image in a TUM folder, s (TUM's
#: associate.py default).
TUM_MAX_DT_S = 0.02


def _run_camera(run: RunOutput, folder: Path) -> CameraModel:
    """The camera of the run when the folder has no calibration of its own."""
    if run.camera_model is not None:
        return run.camera_model
    intrinsics = run.config.get("intrinsics_path") if isinstance(run.config, dict) else None
    if intrinsics:
        from ratkf_cli.logio.intrinsics import load_intrinsics

        return load_intrinsics(Path(intrinsics), "/camera/rgb/image_color")
    raise TruthSourceError(
        f"{folder}: the folder name says no freiburg1/2/3 camera and the output {run.path} "
        "holds no CameraInfo nor --intrinsics path: no camera model for the depth truth"
    )


def tum_depth_truth(
    folder: Path,
    s: Sightings,
    run: RunOutput,
    *,
    max_dt_s: float | None = None,
    depth_topic: str | None = None,
    interpolation: str = "nearest",
    edge_radius_px: int = EDGE_RADIUS_PX,
    edge_jump: float = EDGE_JUMP,
) -> TruthPoints:
    """Depth truth from a TUM folder (see the module docstring).

    Args:
        folder: the TUM folder (``rgb.txt``, ``depth.txt``, ``depth/``).
        s: the landmarks to score.
        run: the run's output (its camera poses, and its camera if the folder has none).
        max_dt_s: largest gap to a depth image, s; ``None``: :data:`TUM_MAX_DT_S`.
        depth_topic: the depth topic; ``None``: the folder's ``/camera/depth/image``.
        interpolation: ``nearest`` or ``bilinear``.
        edge_radius_px: the depth-edge test's support half side, px (0: no test), and
        edge_jump: its relative jump (:func:`~ratkf_cli.evaluation.truth.depth_truth`).

    Raises:
        TruthSourceError: no ``depth.txt``, no camera model, or no depth image near any
            first sighting.
    """
    if not (folder / "depth.txt").is_file():
        raise TruthSourceError(
            f"{folder}: TUM folder without depth.txt and depth/: no truth for eval (its "
            "ground-truth poses are the run's poses; score the tracks against a "
            "ground-truth-pose triangulation with benchmarks/tum_sequence.py)"
        )
    camera = None if tum_calibration_for(folder) is not None else _run_camera(run, folder)
    dt = TUM_MAX_DT_S if max_dt_s is None else max_dt_s
    return depth_truth(
        folder,
        s,
        run.camera_track,
        depth_topic=depth_topic,
        max_dt_ns=int(round(dt * 1e9)),
        interpolation=interpolation,
        camera=camera,
        edge_radius_px=edge_radius_px,
        edge_jump=edge_jump,
    )
