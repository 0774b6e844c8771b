"""``ratkf report``: plots and a self-contained HTML page from any run output."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ratkf_cli.report import ReportConfig, write_report

__all__ = ["report"]


@click.command(
    epilog="""\b
Examples:
  ratkf report out.mcap report/
  ratkf report out.mcap report/ --truth sample_logs/corridor.mcap.truth.json
  xdg-open report/index.html
"""
)
@click.argument("output", type=click.Path(path_type=Path))
@click.argument("directory", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--truth",
    type=click.Path(path_type=Path),
    default=None,
    help="Also score the run like `ratkf eval --truth SOURCE` and add its table and "
    "figures (DIRECTORY/eval/).",
)
@click.option("--json", "as_json", is_flag=True, help="Print what was written as JSON.")
def report(output: Path, directory: Path, truth: Path | None, as_json: bool) -> None:
    """Write PNGs and DIRECTORY/index.html for the ratkf run output OUTPUT.

    No ground truth is needed: the page shows the run's summary, each method's health
    verdict and findings, and six figures: the top-down map coloured by depth sigma, the
    sigma/depth and track length histograms, the r histogram, the NIS over time against
    chi2(2), and the updates, rejected and corrected per image. The page embeds its
    images and loads nothing from the network (needs ratkf[plot]).
    """
    summary = write_report(ReportConfig(output, directory, truth))
    verdicts = {m: h.verdict for m, h in summary.data.health.items()}
    if as_json:
        doc = {
            "index": str(summary.index),
            "figures": [str(p) for p in summary.figures],
            "health": {m: h.to_dict() for m, h in summary.data.health.items()},
        }
        click.echo(json.dumps(doc, indent=2))
        return
    click.echo(f"{summary.index} ({len(summary.figures)} figures)")
    for method, verdict in verdicts.items():
        click.echo(f"  {method}: {verdict}")
