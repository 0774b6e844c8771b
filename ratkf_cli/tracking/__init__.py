"""Feature tracking: OpenCV pyramidal KLT with grid replenishment."""

from __future__ import annotations

from ratkf_cli.tracking.klt import FeatureTracker, TrackerParams, TrackFrame

__all__ = ["FeatureTracker", "TrackFrame", "TrackerParams"]
