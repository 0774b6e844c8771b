"""The names of the output's topics and ``/diagnostics`` statuses, spelled once.

Every topic a ratkf output holds (``formats/README.md``) is named here: the writer
(:mod:`ratkf_cli.output`) writes them, and the readers of an output (``evaluation``,
``report``, ``layout``) and of an input (``logio``, which must not take an earlier ratkf
output's topics for input) find them through the same functions. This module imports
nothing, so every package can use it without loading the writer.

* ``/ratkf/<method>/<leaf>``: one method's results (:func:`method_topic`, one function
  per leaf: :func:`landmarks_topic`, :func:`map_topic`, …);
* :data:`TRACKS_TOPIC`, :data:`CAMERA_POSE_TOPIC`: shared by the methods;
* :data:`TF_TOPIC`, :data:`TF_STATIC_TOPIC`, :data:`DIAGNOSTICS_TOPIC`: the ROS
  conventional names (shared with copied input topics of the same name);
* the statuses of ``/diagnostics``: ``ratkf/<method>`` (:func:`method_status_name`) and
  :data:`INPUT_STATUS_NAME`.
"""

from __future__ import annotations

import re

__all__ = [
    "CAMERA_POSE_TOPIC",
    "DIAGNOSTICS_TOPIC",
    "INPUT_STATUS_NAME",
    "METHOD_LEAVES",
    "OUTPUT_NAMESPACE",
    "TF_STATIC_TOPIC",
    "TF_TOPIC",
    "TRACKS_TOPIC",
    "cloud_topic",
    "diagnostics_topic",
    "ellipsoids_topic",
    "is_output_topic",
    "landmarks_topic",
    "map_cloud_topic",
    "map_topic",
    "method_status_name",
    "method_topic",
    "retired_topic",
    "split_method_topic",
    "status_method",
    "validate_method_name",
]

#: Prefix of every topic the writer owns (copied input topics may not use it).
OUTPUT_NAMESPACE = "/ratkf/"
#: The tracked features drawn on the image (``foxglove_msgs/ImageAnnotations``).
TRACKS_TOPIC = "/ratkf/tracks"
#: The camera pose used at each image (``geometry_msgs/PoseStamped``).
CAMERA_POSE_TOPIC = "/ratkf/camera_pose"
#: The transforms (``tf2_msgs/TFMessage``); shared with a copied input ``/tf``.
TF_TOPIC = "/tf"
#: The static transforms (``tf2_msgs/TFMessage``, latched), as ``ratkf simulate`` writes them.
TF_STATIC_TOPIC = "/tf_static"
#: The per-image ``diagnostic_msgs/DiagnosticArray``.
DIAGNOSTICS_TOPIC = "/diagnostics"

#: The ``<leaf>`` of every ``/ratkf/<method>/<leaf>`` topic.
METHOD_LEAVES = ("landmarks", "diagnostics", "map", "retired", "cloud", "map_cloud", "ellipsoids")

#: Prefix of the ``/diagnostics`` status names.
_STATUS_PREFIX = "ratkf/"
#: The ``/diagnostics`` status of the skipped input messages.
INPUT_STATUS_NAME = "ratkf/input"

_METHOD_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_\-]*")


def validate_method_name(method: str) -> str:
    """Check that ``method`` can name the topics ``/ratkf/<method>/…``.

    Args:
        method: estimation method name, e.g. ``"idp-rational"``.

    Returns:
        ``method`` unchanged.

    Raises:
        ValueError: empty, or a character other than ASCII letters, digits, ``_`` and ``-``
            (a programming error: method names come from a fixed set).
    """
    if not _METHOD_RE.fullmatch(method):
        raise ValueError(f"method name {method!r} cannot name an output topic")
    return method


def method_topic(method: str, leaf: str) -> str:
    """The topic ``/ratkf/<method>/<leaf>``.

    Args:
        method: estimation method name, e.g. ``"rational"``.
        leaf: one of :data:`METHOD_LEAVES`.

    Returns:
        The topic name.

    Raises:
        ValueError: ``method`` cannot name a topic (:func:`validate_method_name`), or
            ``leaf`` is not one of :data:`METHOD_LEAVES` (programming errors).
    """
    if leaf not in METHOD_LEAVES:
        raise ValueError(f"{leaf!r} is not an output topic leaf")
    return f"{OUTPUT_NAMESPACE}{validate_method_name(method)}/{leaf}"


def landmarks_topic(method: str) -> str:
    """``/ratkf/<method>/landmarks``: the landmarks created or updated at each image."""
    return method_topic(method, "landmarks")


def diagnostics_topic(method: str) -> str:
    """``/ratkf/<method>/diagnostics``: the method's ``FrameDiagnostics`` of each image."""
    return method_topic(method, "diagnostics")


def map_topic(method: str) -> str:
    """``/ratkf/<method>/map``: the method's maps (the final one at the last stamp)."""
    return method_topic(method, "map")


def retired_topic(method: str) -> str:
    """``/ratkf/<method>/retired``: the landmarks whose track ended at each image."""
    return method_topic(method, "retired")


def cloud_topic(method: str) -> str:
    """``/ratkf/<method>/cloud``: the landmarks as a ``PointCloud2``."""
    return method_topic(method, "cloud")


def map_cloud_topic(method: str) -> str:
    """``/ratkf/<method>/map_cloud``: the final map as one ``PointCloud2``."""
    return method_topic(method, "map_cloud")


def ellipsoids_topic(method: str) -> str:
    """``/ratkf/<method>/ellipsoids``: the converged landmarks' covariance ellipsoids."""
    return method_topic(method, "ellipsoids")


def is_output_topic(topic: str) -> bool:
    """Whether ``topic`` lies in the writer's own namespace ``/ratkf/``.

    Such an input topic (e.g. from replaying an earlier ratkf output) cannot be copied,
    nor read as input: it would mix with this run's results.

    Args:
        topic: a topic name.

    Returns:
        ``True`` for ``/ratkf`` and every topic below it.
    """
    return topic == OUTPUT_NAMESPACE.rstrip("/") or topic.startswith(OUTPUT_NAMESPACE)


def split_method_topic(topic: str) -> tuple[str, str] | None:
    """``(method, leaf)`` of a topic ``/ratkf/<method>/<leaf>``, else ``None``.

    Any non-empty ``leaf`` is accepted (an output of another version may hold others);
    :data:`TRACKS_TOPIC` and :data:`CAMERA_POSE_TOPIC` have no leaf and give ``None``.
    """
    if not topic.startswith(OUTPUT_NAMESPACE):
        return None
    parts = topic[len(OUTPUT_NAMESPACE) :].split("/", 1)
    if len(parts) == 2 and parts[0] and parts[1]:
        return parts[0], parts[1]
    return None


def method_status_name(method: str) -> str:
    """The name ``ratkf/<method>`` of a method's status in ``/diagnostics``."""
    return f"{_STATUS_PREFIX}{method}"


def status_method(name: str) -> str | None:
    """The method of a ``/diagnostics`` status named ``ratkf/<method>``, else ``None``
    (also for :data:`INPUT_STATUS_NAME`)."""
    if not name.startswith(_STATUS_PREFIX) or name == INPUT_STATUS_NAME:
        return None
    return name[len(_STATUS_PREFIX) :]
