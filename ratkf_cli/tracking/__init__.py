"""Feature tracking: OpenCV pyramidal KLT, or ORB/SIFT descriptor tracks gated by the poses.

:func:`make_tracker` builds the tracker a ``--tracker`` kind names; ``auto`` is resolved
first by :func:`choose_tracker` from the interval between the first two images: KLT
assumes small motion between images and loses most tracks at low frame rates, where
descriptor tracks (ORB: the cheaper) survive.
"""

from __future__ import annotations

from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.tracking.descriptor import DescriptorTracker
from ratkf_cli.tracking.klt import TRACKER_KINDS, FeatureTracker, TrackerParams, TrackFrame

__all__ = [
    "AUTO_MIN_KLT_HZ",
    "TRACKER_KINDS",
    "DescriptorTracker",
    "FeatureTracker",
    "Tracker",
    "TrackFrame",
    "TrackerParams",
    "choose_tracker",
    "make_tracker",
]

#: ``auto`` takes KLT at this image rate and above (Hz), ORB below.
AUTO_MIN_KLT_HZ = 5.0

Tracker = FeatureTracker | DescriptorTracker


def choose_tracker(kind: str, interval_s: float | None) -> tuple[str, str]:
    """The tracker kind to run and why (one line).

    Args:
        kind: ``klt``, ``orb``, ``sift`` or ``auto``.
        interval_s: seconds between the first two images, or ``None`` (one image only).

    Returns:
        ``(kind, reason)``; ``reason`` is ``""`` unless ``kind`` was ``auto``.
    """
    if kind != "auto":
        return kind, ""
    if interval_s is None or interval_s <= 0:
        return "klt", "auto: klt (one image: no frame rate)"
    rate = 1.0 / interval_s
    if rate >= AUTO_MIN_KLT_HZ:
        return "klt", f"auto: klt (images at {rate:.3g} Hz, KLT from {AUTO_MIN_KLT_HZ:g} Hz)"
    return "orb", (
        f"auto: orb descriptor tracks (images at {rate:.3g} Hz, below the "
        f"{AUTO_MIN_KLT_HZ:g} Hz at which KLT's small-motion assumption holds)"
    )


def make_tracker(camera: CameraModel, params: TrackerParams) -> Tracker:
    """The tracker of ``params.kind`` (``klt``, ``orb`` or ``sift``; resolve ``auto`` with
    :func:`choose_tracker` first)."""
    if params.kind == "klt":
        return FeatureTracker(camera, params)
    if params.kind in ("orb", "sift"):
        return DescriptorTracker(camera, params)
    raise ValueError(f"tracker kind {params.kind!r}: resolve auto with choose_tracker")
