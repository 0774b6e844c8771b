"""``ratkf paper`` as a library call: run the experiments, write figures and a table."""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ratkf_cli.errors import ConfigError
from ratkf_cli.paper.example2d import Example2D, example_2d
from ratkf_cli.paper.montecarlo import (
    NEES_997,
    MonteCarloConfig,
    MonteCarloResult,
    run_monte_carlo,
)
from ratkf_cli.paper.sweep import Sweep, innovation_sweep

__all__ = ["PaperConfig", "PaperResult", "markdown_report", "run_paper"]


@dataclass(frozen=True, slots=True)
class PaperConfig:
    """What ``ratkf paper`` does.

    Attributes:
        outdir: folder of the PNGs, ``results.md`` and ``results.json`` (created).
        monte_carlo: the Monte-Carlo study's size and seed.
        figures: write the PNGs (needs matplotlib).
    """

    outdir: Path
    monte_carlo: MonteCarloConfig = field(default_factory=MonteCarloConfig)
    figures: bool = True


@dataclass(slots=True)
class PaperResult:
    """The numbers behind the figures and the files written."""

    example: Example2D
    sweep: Sweep
    monte_carlo: MonteCarloResult
    files: list[Path] = field(default_factory=list)
    elapsed_s: float = 0.0


def _pct(x: float) -> str:
    return f"{100 * x:.1f}"


def markdown_report(res: PaperResult) -> str:
    """The markdown table and notes of ``results.md``."""
    ex, sw, mc = res.example, res.sweep, res.monte_carlo
    cfg = mc.config
    lines = [
        "# ratkf paper: the experiments of Féraud et al. (FUSION 2011), and beyond",
        "",
        "## 2-D example h = y/x (Fig. 2-5)",
        "",
        f"- true point {ex.true_point.tolist()}, prior {ex.prior_x.round(4).tolist()}, "
        f"observation {ex.observation:.4f}",
        f"- Kalman update (eq. 1-4): {ex.ekf_x.round(4).tolist()} (behind the observers: "
        f"depth {ex.ekf_x[0]:.3f})",
        f"- corrected update (eq. 11-12): r = {ex.r:.4f}, {ex.rational_x.round(4).tolist()} "
        "(on the line of sight, at the real point)",
        "",
        "## Innovation sweep (Fig. 6)",
        "",
        "| innovation (px) | distance without correction (m) | with correction (m) | r |",
        "|---:|---:|---:|---:|",
    ]
    for i in range(sw.innovations_px.shape[0]):
        if int(sw.innovations_px[i]) in (1, 5, 10, 20, 30, 50, 70, 100):
            lines.append(
                f"| {sw.innovations_px[i]:.0f} | {sw.ekf_distance[i]:.3f} | "
                f"{sw.rational_distance[i]:.4f} | {sw.r[i]:.3f} |"
            )
    lines += [
        "",
        "## Monte-Carlo study on simulated projections",
        "",
        f"{cfg.landmarks} landmarks per setting in groups of {cfg.group_size} sharing a "
        f"random trajectory ({cfg.images} images after the first sighting, baseline 5-50 % "
        f"of the depth) and a true depth (2-20 m); true projections plus Gaussian pixel noise "
        f"σ = {cfg.pixel_sigma_px} px; undelayed initialisation at the first noisy pixel with "
        "the depth 3 times too far (`far`) or 3 times too near (`near`), σ = d₀/2 along the "
        f"ray. Integrity: NEES ≤ χ²₃(0.997) = {NEES_997:.2f} (diverged landmarks fail); "
        "ANEES = mean NEES over the landmarks that did not diverge (3 = consistent, the "
        "definition of `ratkf eval`). "
        f"Time per update: one batch of {cfg.timing_landmarks} landmarks "
        f"({min(cfg.timing_landmarks, 1000)} for pf, {cfg.pf_particles} particles each).",
        "",
        "| setting | method | diverged % | median rel. error % | integrity % | ANEES "
        "| µs / update |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for s in mc.scores:
        anees = f"{s.anees:.3g}" if math.isfinite(s.anees) else "inf"
        flag = "" if 2.1 <= s.anees <= 4.5 and s.integrity >= 0.95 else " (inconsistent)"
        lines.append(
            f"| {s.setting} | {s.method} | {_pct(s.divergence_rate)} | "
            f"{_pct(s.median_rel_error)} | {_pct(s.integrity)} | {anees}{flag} | "
            f"{s.us_per_update:.2f} |"
        )
    lines += _against_batch(mc)
    lines += [
        "",
        "Notes:",
        "",
        "- `far`: the plain EKF's first update overshoots the observation and leaves many "
        "points behind the camera (the paper's divergence); the rational correction "
        "(`rational`, `idp-rational`) stops it and keeps the covariance consistent.",
        "- `near` is a known weakness of Cartesian (XYZ) filters, corrected or not: the "
        "initial ellipsoid σ = d₀/2 along the ray does not reach a point 3 times farther "
        "(4σ away), and its across-ray width, σpx·d₀/f, is 3 times too small; the estimate "
        "stays short and overconfident (`ekf`, `rational`, `ukf`, `pf` are inconsistent). The "
        "fix is the inverse-depth parametrisation (`idp`, `idp-rational`): a Gaussian in "
        "ρ = 1/d covers depths from near to infinity and the ray's direction is an angle, "
        "independent of the depth guess, so both settings stay consistent. (A wider initial "
        "σ along the ray helps an XYZ filter only partly: the ellipsoid stays symmetric in "
        "depth.)",
        "- `pf` is a regularised particle filter per landmark: its cost is hundreds of "
        "times a Kalman update, and with a static state the particle cloud impoverishes "
        "(ANEES above 3).",
        "",
        f"Run time: {res.elapsed_s:.1f} s.",
        "",
    ]
    return "\n".join(lines)


def _against_batch(mc: MonteCarloResult) -> list[str]:
    """The table of every method against the offline optimum ``batch`` (issue 20)."""
    if "batch" not in mc.config.methods:
        return []
    lines = [
        "",
        "### Every method against the optimum",
        "",
        "`batch` is the offline reference, not a filter: each landmark's multi-view "
        "least-squares position from all its sightings (DLT start, Levenberg-Marquardt, "
        "covariance = inverse information, same noise model), which uses the future. It "
        "does not depend on the initial depth. `× batch`: the method's median relative "
        "error over batch's, same landmarks and setting.",
        "",
        "| setting | method | median rel. error % | × batch | integrity % | ANEES | µs / update |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for setting in mc.config.settings:
        ref = mc.score("batch", setting)
        for m in mc.config.methods:
            sc = mc.score(m, setting)
            ratio = sc.median_rel_error / ref.median_rel_error if ref.median_rel_error else math.inf
            anees = f"{sc.anees:.3g}" if math.isfinite(sc.anees) else "inf"
            lines.append(
                f"| {setting} | {m} | {_pct(sc.median_rel_error)} | {ratio:.2f} | "
                f"{_pct(sc.integrity)} | {anees} | {sc.us_per_update:.2f} |"
            )
    return lines


def _json(res: PaperResult) -> dict[str, object]:
    ex, sw = res.example, res.sweep
    return {
        "example_2d": {
            "r": ex.r,
            "prior": ex.prior_x.tolist(),
            "ekf": ex.ekf_x.tolist(),
            "rational": ex.rational_x.tolist(),
        },
        "sweep": {
            "innovations_px": sw.innovations_px.tolist(),
            "ekf_distance_m": sw.ekf_distance.tolist(),
            "rational_distance_m": sw.rational_distance.tolist(),
            "r": sw.r.tolist(),
        },
        "monte_carlo": {
            "config": {
                k: list(v) if isinstance(v, tuple) else v
                for k, v in asdict(res.monte_carlo.config).items()
            },
            "scores": [
                {**asdict(s), "divergence_rate": s.divergence_rate} for s in res.monte_carlo.scores
            ],
        },
        "elapsed_s": res.elapsed_s,
    }


def run_paper(config: PaperConfig) -> PaperResult:
    """Run every experiment and write ``results.md``, ``results.json`` and the PNGs.

    Raises:
        ConfigError: the output folder cannot be created, or matplotlib is missing.
    """
    started = time.perf_counter()
    try:
        config.outdir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"{config.outdir}: cannot create the output folder: {err}") from err
    res = PaperResult(example_2d(), innovation_sweep(), run_monte_carlo(config.monte_carlo))
    if config.figures:
        from ratkf_cli.paper.figures import write_figures

        res.files += write_figures(config.outdir, res.example, res.sweep, res.monte_carlo)
    res.elapsed_s = time.perf_counter() - started
    md = config.outdir / "results.md"
    js = config.outdir / "results.json"
    md.write_text(markdown_report(res), encoding="utf-8")
    js.write_text(json.dumps(_json(res), indent=2, allow_nan=True), encoding="utf-8")
    res.files += [md, js]
    return res
