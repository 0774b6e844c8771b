"""``ratkf paper``: reproduce the paper's experiments, write figures and a table."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import click

from ratkf_cli.paper import MonteCarloConfig, PaperConfig, run_paper

__all__ = ["paper"]

#: ``--quick``: a small Monte-Carlo study (for tests and a first look).
QUICK = MonteCarloConfig(landmarks=200, timing_landmarks=2000, pf_particles=200)


@click.command(
    epilog="""\b
Examples:
  ratkf paper paper_out
  ratkf paper /tmp/p --quick --seed 3
"""
)
@click.argument("outdir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--quick", is_flag=True, help="Small Monte-Carlo study (200 landmarks per setting).")
@click.option(
    "--landmarks",
    type=click.IntRange(min=10),
    default=None,
    help="Landmarks per Monte-Carlo setting. [default: 2000, 200 with --quick]",
)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Seed of the Monte-Carlo study.",
)
@click.option("--no-figures", is_flag=True, help="Write the table only (no matplotlib needed).")
def paper(outdir: Path, quick: bool, landmarks: int | None, seed: int, no_figures: bool) -> None:
    """Reproduce the paper's figures and compare every method, into OUTDIR.

    Writes the 2-D example h = y/x (fig2-fig5), the innovation sweep (fig6), a
    Monte-Carlo study of every method on simulated projections (monte_carlo.png), and
    results.md / results.json with the numbers behind them.
    """
    mc = QUICK if quick else MonteCarloConfig()
    mc = replace(mc, seed=seed, landmarks=landmarks or mc.landmarks)
    res = run_paper(PaperConfig(outdir=outdir, monte_carlo=mc, figures=not no_figures))
    for s in res.monte_carlo.scores:
        click.echo(
            f"{s.setting:5s} {s.method:13s} diverged {100 * s.divergence_rate:5.1f} %  "
            f"median error {100 * s.median_rel_error:6.2f} %  integrity "
            f"{100 * s.integrity:5.1f} %  ANEES {s.anees:9.3g}  {s.us_per_update:8.2f} µs/update"
        )
    click.echo(f"wrote {len(res.files)} files to {outdir} in {res.elapsed_s:.1f} s")
