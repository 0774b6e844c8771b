"""The paper's experiments and figures (``ratkf paper``), and a Monte-Carlo comparison.

- :mod:`~ratkf_cli.paper.example2d`: the 2-D example ``h = y/x`` (Fig. 2-5);
- :mod:`~ratkf_cli.paper.sweep`: the innovation sweep (Fig. 6);
- :mod:`~ratkf_cli.paper.montecarlo`: every method on simulated projections;
- :mod:`~ratkf_cli.paper.figures`: the PNGs (matplotlib, lazily imported);
- :mod:`~ratkf_cli.paper.report`: :func:`run_paper`, the markdown table.
"""

from __future__ import annotations

from ratkf_cli.paper.example2d import Example2D, example_2d
from ratkf_cli.paper.montecarlo import MethodScore, MonteCarloConfig, MonteCarloResult
from ratkf_cli.paper.report import PaperConfig, PaperResult, markdown_report, run_paper
from ratkf_cli.paper.sweep import Sweep, innovation_sweep

__all__ = [
    "Example2D",
    "MethodScore",
    "MonteCarloConfig",
    "MonteCarloResult",
    "PaperConfig",
    "PaperResult",
    "Sweep",
    "example_2d",
    "innovation_sweep",
    "markdown_report",
    "run_paper",
]
