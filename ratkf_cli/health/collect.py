"""The health figures of a whole run, collected while it streams, and its verdicts.

:class:`RunHealth` holds one :class:`~ratkf_cli.health.stats.MethodStats` per method and
the run's :class:`~ratkf_cli.health.stats.TrackStats`; at the end of the run
:meth:`RunHealth.verdicts` gives every method its :func:`~ratkf_cli.health.verdict.judge`
verdict from those figures and the run's image counts (no truth needed).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from ratkf_cli.health.stats import MethodStats, TrackStats
from ratkf_cli.health.verdict import Health, RunFacts, judge
from ratkf_cli.skips import IMAGE_SKIP_REASONS

__all__ = ["RunHealth"]


class RunHealth:
    """The figures of every method's health verdict, collected image by image.

    Attributes:
        methods: the statistics of each method's updates (``add`` them per image).
        tracks: the track lengths of the run (``add`` the track ids of each image).
    """

    def __init__(self, methods: Iterable[str]) -> None:
        self.methods = {m: MethodStats() for m in methods}
        self.tracks = TrackStats()

    def verdicts(
        self,
        images_total: int,
        images_processed: int,
        skipped: Mapping[str, int],
        pixel_sigma_px: float,
        landmarks: Mapping[str, tuple[int, int]],
    ) -> dict[str, Health]:
        """Every method's verdict.

        Args:
            images_total: images on the camera topic.
            images_processed: images used.
            skipped: skipped messages per reason (those that cost an image are judged).
            pixel_sigma_px: the declared pixel noise σ, px.
            landmarks: per method, the landmarks created and the landmarks diverged.

        Returns:
            The verdict of each method, in the order of ``landmarks``.
        """
        facts = RunFacts(
            images_total=images_total,
            images_processed=images_processed,
            image_skips={r: n for r, n in skipped.items() if r in IMAGE_SKIP_REASONS},
            track_length_median=self.tracks.median_length(),
            pixel_sigma_px=pixel_sigma_px,
        )
        return {
            method: judge(self.methods[method].facts(created, diverged), facts)
            for method, (created, diverged) in landmarks.items()
        }
