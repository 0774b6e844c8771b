"""How the output looks in Foxglove: status colours, opacities and stroke sizes.

Colours are RGBA in ``[0, 1]``. The status colours are those of the plots
(``evaluation/plots.py``); the cloud packs them (:func:`ratkf_cli.output.cloud.cloud_rgba`),
the ellipsoid markers and track annotations use them as they are.
"""

from __future__ import annotations

from ratkf_cli.estimation.records import STATUS_DIVERGED, STATUS_LOST, STATUS_TRACKED

__all__ = [
    "CLOUD_ALPHA_CONVERGED",
    "CLOUD_ALPHA_NOT_CONVERGED",
    "STATUS_RGBA",
    "TAIL_RGBA",
    "TAIL_THICKNESS_PX",
    "TRACK_NEW_RGBA",
    "TRACK_OLD_RGBA",
    "TRACK_POINT_PX",
    "UNKNOWN_STATUS_RGBA",
]


#: Colour of each landmark status: the status colours of the plots (evaluation/plots.py).
STATUS_RGBA: dict[int, tuple[float, float, float, float]] = {
    STATUS_TRACKED: (0x1A / 255, 0x9E / 255, 0x1A / 255, 0.45),  # green #1a9e1a
    STATUS_LOST: (0x7F / 255, 0x7F / 255, 0x7F / 255, 0.30),  # grey #7f7f7f
    STATUS_DIVERGED: (0xD6 / 255, 0x20 / 255, 0x20 / 255, 0.60),  # red #d62020
}
#: Cloud point opacity of a converged landmark and of one not converged yet (faded).
CLOUD_ALPHA_CONVERGED = 1.0
CLOUD_ALPHA_NOT_CONVERGED = 0.35
UNKNOWN_STATUS_RGBA = (1.00, 0.00, 1.00, 0.60)  # magenta: a status value outside STATUS_*
TRACK_OLD_RGBA = (0.00, 1.00, 0.00, 1.00)  # green: a track seen before
TRACK_NEW_RGBA = (1.00, 0.85, 0.00, 1.00)  # yellow: a track born at this image
TAIL_RGBA = (0.00, 0.75, 1.00, 0.90)  # light blue
TRACK_POINT_PX = 4.0  # point diameter on the image, px
TAIL_THICKNESS_PX = 1.5  # tail stroke, px
