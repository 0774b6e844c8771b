"""ratkf: landmark estimation from robot logs with the rational Kalman gain correction.

The method is Féraud, Chapuis, Aufrère and Checchin, "Improving results of rational
non-linear observation functions using a Kalman filter correction" (FUSION 2011).
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
