"""PNG figures of the paper's experiments (matplotlib, imported lazily, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import PLOT_INSTALL_HINT, ConfigError
from ratkf_cli.paper.example2d import Example2D
from ratkf_cli.paper.montecarlo import MonteCarloResult
from ratkf_cli.paper.sweep import Sweep

__all__ = ["write_figures"]


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise ConfigError(
            f"ratkf paper draws figures with matplotlib, which is not installed ({err}): "
            f"{PLOT_INSTALL_HINT}, or pass --no-figures"
        ) from err
    return plt


def _ellipse(x: NDArray[np.float64], P: NDArray[np.float64], k: float = 3.0) -> NDArray[np.float64]:
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    t = np.linspace(0.0, 2.0 * np.pi, 200)
    circle = np.stack([np.cos(t), np.sin(t)])
    return (x[:, None] + k * V @ (np.sqrt(np.maximum(w, 0.0))[:, None] * circle)).T


def _observer(ax: Any, T: NDArray[np.float64], label: str | None = None) -> None:
    # paper axes: x = depth (plotted vertically), y = lateral (plotted horizontally)
    ax.plot(T[1], T[0], marker="^", color="tab:blue", markersize=12, label=label)
    ax.annotate(
        "",
        xy=(T[1], T[0] + 1.0),
        xytext=(T[1], T[0]),
        arrowprops={"arrowstyle": "->", "color": "tab:blue"},
    )


def _fig_2d(plt: Any, ex: Example2D, stage: int, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(5, 6))
    _observer(ax, ex.observers[0], "observer 1")
    ax.plot(
        [0, ex.true_point[1] * 3],
        [0, ex.true_point[0] * 3],
        color="tab:green",
        lw=0.8,
        label="line of sight 1",
    )
    ax.plot(
        ex.true_point[1],
        ex.true_point[0],
        "*",
        color="tab:green",
        markersize=14,
        label="real point",
    )
    el = _ellipse(ex.prior_x, ex.prior_P)
    ax.plot(
        ex.prior_x[1], ex.prior_x[0], "x", color="tab:red", markersize=10, label="initial point"
    )
    ax.plot(el[:, 1], el[:, 0], color="tab:blue", lw=2, label="initial 3σ ellipse")
    if stage >= 3:
        T = ex.observers[1]
        _observer(ax, T, "observer 2")
        far = T + 3.0 * (ex.true_point - T)
        ax.plot(
            [T[1], far[1]],
            [T[0], far[0]],
            color="tab:purple",
            lw=0.8,
            ls="--",
            label="line of sight 2",
        )
    if stage == 4:
        el = _ellipse(ex.ekf_x, ex.ekf_P)
        ax.plot(
            ex.ekf_x[1],
            ex.ekf_x[0],
            "o",
            color="tab:green",
            mfc="none",
            markersize=10,
            label="Kalman update (behind the observers)",
        )
        ax.plot(el[:, 1], el[:, 0], color="tab:red", lw=2)
    if stage == 5:
        el = _ellipse(ex.rational_x, ex.rational_P)
        ax.plot(
            ex.rational_x[1],
            ex.rational_x[0],
            "o",
            color="black",
            mfc="none",
            markersize=10,
            label=f"corrected update (r = {ex.r:.3f})",
        )
        ax.plot(el[:, 1], el[:, 0], color="tab:red", lw=2)
    ax.set_xlabel("y (lateral)")
    ax.set_ylabel("x (depth)")
    ax.set_title(
        {
            2: "Fig. 2: initialisation",
            3: "Fig. 3: second observer",
            4: "Fig. 4: Kalman update",
            5: "Fig. 5: corrected update",
        }[stage]
    )
    ax.set_xlim(-4, 5)
    ax.set_ylim(-8, 17)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_sweep(plt: Any, sw: Sweep, path: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    ax = axes[0]
    ray = sw.prior_x / sw.prior_x[2]
    ax.plot([0, ray[0] * 16], [0, 16], color="tab:green", lw=1, label="first line of sight")
    ax.plot(0, 0, "^", color="tab:blue", markersize=12, label="bases")
    ax.plot(sw.second_center[0], sw.second_center[2], "^", color="tab:blue", markersize=12)
    ax.plot(sw.prior_x[0], sw.prior_x[2], "kx", markersize=10, label="virtual point")
    for i in range(0, sw.innovations_px.shape[0], 10):
        tp = sw.true_points[i]
        ax.plot([sw.second_center[0], tp[0]], [sw.second_center[2], tp[2]], "r:", lw=0.6)
    ax.plot(sw.true_points[:, 0], sw.true_points[:, 2], "r+", label="triangulated points")
    ax.plot(
        sw.ekf_points[:, 0],
        sw.ekf_points[:, 2],
        ".",
        color="tab:orange",
        ms=4,
        label="updates without correction",
    )
    ax.plot(
        sw.rational_points[:, 0],
        sw.rational_points[:, 2],
        ".",
        color="black",
        ms=3,
        label="corrected updates",
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z, depth (m)")
    ax.set_title("Fig. 6a: the experiment (top view)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    for ax, d, title in (
        (axes[1], sw.ekf_distance, "Fig. 6b: without correction"),
        (axes[2], sw.rational_distance, "Fig. 6c: with correction"),
    ):
        ax.plot(sw.innovations_px, d, ".-")
        ax.set_xlabel("innovation (px)")
        ax.set_ylabel("distance to the real point (m)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_monte_carlo(plt: Any, mc: MonteCarloResult, path: Path) -> None:
    settings = list(mc.config.settings)
    methods = list(mc.config.methods)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    width = 0.8 / len(settings)
    xs = np.arange(len(methods))
    for k, setting in enumerate(settings):
        sc = [mc.score(m, setting) for m in methods]
        off = xs + (k - (len(settings) - 1) / 2) * width
        axes[0].bar(off, [100 * s.divergence_rate for s in sc], width, label=setting)
        axes[1].bar(off, [100 * s.integrity for s in sc], width, label=setting)
        axes[2].bar(off, [min(s.anees, 1e3) for s in sc], width, label=setting)
    axes[1].axhline(99.7, color="k", lw=0.8, ls="--")
    axes[2].axhline(3.0, color="k", lw=0.8, ls="--")
    axes[2].set_yscale("log")
    for ax, title in zip(
        axes,
        (
            "divergence (%)",
            "integrity (%): truth in 99.7 % ellipsoid",
            "ANEES = mean NEES (3 = consistent; clipped at 1000)",
        ),
        strict=True,
    ):
        ax.set_xticks(xs, methods, rotation=30)
        ax.set_title(title)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(outdir: Path, ex: Example2D, sw: Sweep, mc: MonteCarloResult) -> list[Path]:
    """Write every PNG into ``outdir``; returns their paths."""
    plt = _pyplot()
    paths = []
    for stage in (2, 3, 4, 5):
        p = outdir / f"fig{stage}_2d_example.png"
        _fig_2d(plt, ex, stage, p)
        paths.append(p)
    p = outdir / "fig6_innovation_sweep.png"
    _fig_sweep(plt, sw, p)
    paths.append(p)
    p = outdir / "monte_carlo.png"
    _fig_monte_carlo(plt, mc, p)
    paths.append(p)
    return paths
