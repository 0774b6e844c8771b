"""Camera intrinsics from a calibration file, for logs without CameraInfo (``--intrinsics``).

Two layouts are read:

- ROS ``camera_calibration`` YAML (``image_width``, ``image_height``, ``camera_matrix``,
  ``distortion_model``, ``distortion_coefficients``), as written by
  ``cameracalibrator.py`` and read by ``camera_info_manager``;
- Kalibr camchain YAML (``cam0: {camera_model: pinhole, intrinsics: [fu, fv, pu, pv],
  distortion_model: radtan|equidistant|none, distortion_coeffs, resolution, rostopic}``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from ruamel.yaml import YAML
from ruamel.yaml.error import YAMLError

from ratkf_cli.errors import ConfigError, RatkfError
from ratkf_cli.geometry.camera import CameraModel

__all__ = ["load_intrinsics"]

#: Kalibr distortion model names → ROS ``distortion_model``.
_KALIBR_MODELS = {"radtan": "plumb_bob", "equidistant": "equidistant", "none": "plumb_bob"}


def _matrix(node: Any, key: str, path: Path) -> list[float]:
    value = node.get(key) if isinstance(node, dict) else None
    if isinstance(value, dict):
        value = value.get("data")
    if not isinstance(value, list):
        raise ConfigError(f"{path}: {key!r} must be a list or a {{rows, cols, data}} table")
    try:
        return [float(v) for v in value]
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{path}: {key!r} holds a non-number: {value!r}") from err


def _ros_calibration(doc: dict[str, Any], path: Path) -> CameraModel:
    k = _matrix(doc, "camera_matrix", path)
    d = _matrix(doc, "distortion_coefficients", path) if "distortion_coefficients" in doc else []
    try:
        width, height = int(doc["image_width"]), int(doc["image_height"])
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"{path}: image_width and image_height must be integers") from err
    if len(k) != 9:
        raise ConfigError(f"{path}: camera_matrix has {len(k)} values, expected 9")
    model = str(doc.get("distortion_model", "plumb_bob"))
    return CameraModel(width, height, np.reshape(k, (3, 3)), np.asarray(d), model)


def _kalibr_camera(cam: dict[str, Any], name: str, path: Path) -> CameraModel:
    if str(cam.get("camera_model", "pinhole")) != "pinhole":
        raise ConfigError(
            f"{path}: {name}: camera_model {cam.get('camera_model')!r} is not supported "
            f"(only pinhole)"
        )
    kalibr_model = str(cam.get("distortion_model", "none"))
    model = _KALIBR_MODELS.get(kalibr_model)
    if model is None:
        raise ConfigError(
            f"{path}: {name}: distortion_model {kalibr_model!r} is not supported "
            f"(known: {', '.join(_KALIBR_MODELS)})"
        )
    fu, fv, pu, pv = (_matrix(cam, "intrinsics", path) + [0.0] * 4)[:4]
    d = _matrix(cam, "distortion_coeffs", path) if "distortion_coeffs" in cam else []
    if kalibr_model == "none":
        d = []
    res = _matrix(cam, "resolution", path)
    if len(res) != 2:
        raise ConfigError(f"{path}: {name}: resolution must be [width, height], got {res!r}")
    K = np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])
    return CameraModel(int(res[0]), int(res[1]), K, np.asarray(d), model)


def load_intrinsics(path: Path, image_topic: str | None = None) -> CameraModel:
    """Read a camera model from a ROS camera_calibration or Kalibr camchain YAML.

    Args:
        path: the YAML file.
        image_topic: the run's image topic; chooses the Kalibr camera whose ``rostopic``
            it is when the file holds several.

    Returns:
        The camera model (``frame_id`` empty: the pipeline takes the image's frame).

    Raises:
        ConfigError: unreadable file, unknown layout or model, several Kalibr cameras
            and none on ``image_topic``.
    """
    try:
        doc = YAML(typ="safe").load(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(f"{path}: no such intrinsics file") from err
    except (OSError, UnicodeDecodeError, YAMLError) as err:
        raise ConfigError(f"{path}: cannot read intrinsics YAML: {err}") from err
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: intrinsics YAML must be a mapping, got {type(doc).__name__}")
    try:
        if "camera_matrix" in doc:
            return _ros_calibration(doc, path)
        cams = {k: v for k, v in doc.items() if isinstance(v, dict) and "intrinsics" in v}
        if not cams:
            raise ConfigError(
                f"{path}: neither a ROS camera_calibration file (camera_matrix) nor a Kalibr "
                f"camchain (cam0: intrinsics)"
            )
        if len(cams) > 1:
            on_topic = [k for k, v in cams.items() if v.get("rostopic") == image_topic]
            if len(on_topic) != 1:
                raise ConfigError(
                    f"{path}: several cameras ({', '.join(sorted(cams))}) and none with "
                    f"rostopic {image_topic!r}"
                )
            name = on_topic[0]
        else:
            name = next(iter(cams))
        return _kalibr_camera(cams[name], name, path)
    except ConfigError:
        raise
    except RatkfError as err:  # CameraModel checks (focal length, model, sizes)
        raise ConfigError(f"{path}: {err}") from err
