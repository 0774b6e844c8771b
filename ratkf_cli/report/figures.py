"""The figures of ``ratkf report`` (matplotlib, Agg backend; no ground truth needed).

- ``map_sigma.png``: top-down (x, y) final map per method, each landmark coloured by its
  depth σ (log scale), the camera path.
- ``sigma_over_depth.png``: histogram of σ/depth after each landmark's last update,
  the low-parallax line at 0.5 marked.
- ``track_lengths.png``: histogram of images per track, the short-track line at 3.
- ``r_histogram.png``: histogram of the applied correction coefficient r.
- ``nis_over_time.png``: per image, the median and the 5-95 % band of the applied
  updates' NIS against the same quantiles of χ²(2).
- ``updates_over_time.png``: updates applied, rejected and corrected per image.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.health import CHI2_2_MEDIAN
from ratkf_cli.health.verdict import LOW_PARALLAX_WARN, SHORT_TRACK_IMAGES
from ratkf_cli.report.data import ReportData

__all__ = ["FIGURE_FILES", "build_figures"]

FIGURE_FILES = (
    "map_sigma.png",
    "sigma_over_depth.png",
    "track_lengths.png",
    "r_histogram.png",
    "nis_over_time.png",
    "updates_over_time.png",
)
#: χ²(2) quantiles of the band drawn under the NIS (5 % and 95 %)
_CHI2_2_Q05 = -2.0 * math.log(0.95)
_CHI2_2_Q95 = -2.0 * math.log(0.05)


def build_figures(plt: Any, data: ReportData) -> list[tuple[str, Any]]:
    """The figures of :data:`FIGURE_FILES` as ``(file name, Figure)`` (the caller closes).

    Args:
        plt: ``matplotlib.pyplot`` with a non-interactive backend.
        data: the run output's report data.
    """
    methods = list(data.run.methods)
    colours = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(methods)}
    figs = [
        _map_sigma(plt, data, methods),
        _sigma_over_depth(plt, data, colours),
        _track_lengths(plt, data, colours),
        _r_histogram(plt, data, colours),
        _nis_over_time(plt, data, colours),
        _updates_over_time(plt, data, colours),
    ]
    return list(zip(FIGURE_FILES, figs, strict=True))


def _seconds(data: ReportData, stamps_ns: NDArray[np.int64]) -> NDArray[np.float64]:
    """Stamps as seconds since the first processed image."""
    track = data.run.camera_track.stamps_ns
    t0 = int(track[0]) if track.size else (int(stamps_ns[0]) if stamps_ns.size else 0)
    out: NDArray[np.float64] = (stamps_ns - t0).astype(np.float64) * 1e-9
    return out


def _no_data(ax: Any, text: str = "no data") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)


def _map_sigma(plt: Any, data: ReportData, methods: list[str]) -> Any:
    from matplotlib.colors import LogNorm

    fig, axes = plt.subplots(
        1, len(methods), figsize=(5.5 * len(methods), 5), squeeze=False, constrained_layout=True
    )
    path = data.run.camera_track.positions
    for ax, m in zip(axes[0], methods, strict=True):
        table = data.run.methods[m].final_map
        # the depth σ of the last update where there is one, else the largest σ axis
        depth_sigma = np.sqrt(np.clip(np.linalg.eigvalsh(table.covariances)[:, -1], 0, None))
        ids, sd, _ = data.updates[m].last_depth_sigma()
        if ids.size:
            rows = np.clip(np.searchsorted(ids, table.ids), 0, ids.size - 1)
            found = ids[rows] == table.ids
            depth_sigma[found] = sd[rows[found]]
        xy = table.positions_xyz[:, :2]
        finite = np.isfinite(xy).all(axis=1) & np.isfinite(depth_sigma) & (depth_sigma > 0)
        if finite.any():
            lo = max(float(depth_sigma[finite].min()), 1e-4)
            hi = max(float(depth_sigma[finite].max()), lo * 10)
            sc = ax.scatter(
                xy[finite, 0],
                xy[finite, 1],
                c=depth_sigma[finite],
                s=6,
                cmap="viridis_r",
                norm=LogNorm(vmin=lo, vmax=hi),
            )
            fig.colorbar(sc, ax=ax, label="depth σ (m)")
        else:
            _no_data(ax, "no landmark")
        if path.size:
            ax.plot(path[:, 0], path[:, 1], "k-", lw=1.2, label="camera path")
            ax.legend(loc="best", fontsize=8)
        ax.set_title(f"{m}: final map ({len(table)} landmarks)")
        ax.set_xlabel(f"x ({data.run.world_frame or 'world'}), m")
        ax.set_ylabel(f"y ({data.run.world_frame or 'world'}), m")
        ax.set_aspect("equal", adjustable="datalim")
    return fig


def _sigma_over_depth(plt: Any, data: ReportData, colours: dict[str, Any]) -> Any:
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    bins = np.logspace(-4, 1, 51)
    drawn = False
    for m, c in colours.items():
        _, _, ratio = data.updates[m].last_depth_sigma()
        ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
        if ratio.size:
            ax.hist(
                np.clip(ratio, bins[0], bins[-1]),
                bins=bins,
                histtype="step",
                color=c,
                lw=1.5,
                label=f"{m} ({ratio.size} landmarks)",
            )
            drawn = True
    ax.axvline(LOW_PARALLAX_WARN, color="#d62020", ls="--", label="σ = depth / 2")
    ax.set_xscale("log")
    ax.set_xlabel("depth σ / depth after the last update")
    ax.set_ylabel("landmarks")
    ax.set_title("Depth uncertainty (right of the line: depth not observed)")
    if not drawn:
        _no_data(ax)
    ax.legend(fontsize=8)
    return fig


def _track_lengths(plt: Any, data: ReportData, colours: dict[str, Any]) -> Any:
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    m = next(iter(colours))  # the tracker is shared: every method has the same tracks
    lengths = data.run.methods[m].final_map.sightings.astype(np.int64)
    if lengths.size:
        top = int(lengths.max())
        bins = np.arange(0.5, top + 1.5, max(1, math.ceil(top / 60)))
        ax.hist(lengths, bins=bins, color=colours[m])
        ax.axvline(
            float(np.median(lengths)), color="k", lw=1.2, label=f"median {np.median(lengths):.0f}"
        )
    else:
        _no_data(ax)
    ax.axvline(SHORT_TRACK_IMAGES, color="#d62020", ls="--", label="short-track line")
    ax.set_xlabel("track length (images)")
    ax.set_ylabel("tracks")
    ax.set_title("Track lengths")
    ax.legend(fontsize=8)
    return fig


def _r_histogram(plt: Any, data: ReportData, colours: dict[str, Any]) -> Any:
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    bins = np.linspace(0.0, 1.0, 41)
    for m, c in colours.items():
        r = data.updates[m].r[data.updates[m].applied]
        if r.size:
            share = 100.0 * float(np.mean(r < 1.0))
            ax.hist(
                r,
                bins=bins,
                histtype="step",
                color=c,
                lw=1.5,
                label=f"{m} ({share:.1f}% corrected)",
            )
    ax.set_yscale("log")
    ax.set_xlabel("applied correction coefficient r (1 = plain EKF step)")
    ax.set_ylabel("updates")
    ax.set_title("Correction coefficient r of the applied updates")
    ax.legend(fontsize=8)
    return fig


def _nis_over_time(plt: Any, data: ReportData, colours: dict[str, Any]) -> Any:
    fig, ax = plt.subplots(figsize=(9, 4.5), constrained_layout=True)
    ax.axhspan(_CHI2_2_Q05, _CHI2_2_Q95, color="#bbbbbb", alpha=0.4, label="χ²(2) 5-95 %")
    ax.axhline(CHI2_2_MEDIAN, color="#555555", ls="--", lw=1, label="χ²(2) median")
    for m, c in colours.items():
        ups = data.updates[m]
        ok = ups.applied & np.isfinite(ups.nis) & (ups.nis > 0)
        stamps, nis = ups.stamps_ns[ok], ups.nis[ok]
        if not stamps.size:
            continue
        frames, start = np.unique(stamps, return_index=True)
        groups = np.split(nis, start[1:])
        q = np.array([np.percentile(g, [5, 50, 95]) for g in groups])
        t = _seconds(data, frames)
        ax.fill_between(t, q[:, 0], q[:, 2], color=c, alpha=0.2, lw=0)
        ax.plot(t, q[:, 1], color=c, lw=1.5, label=f"{m} median (band 5-95 %)")
    ax.set_yscale("log")
    ax.set_xlabel("time since the first image (s)")
    ax.set_ylabel("NIS of applied updates")
    ax.set_title("NIS over time against χ²(2)")
    ax.legend(fontsize=8, loc="upper right")
    return fig


def _updates_over_time(plt: Any, data: ReportData, colours: dict[str, Any]) -> Any:
    fig, ax = plt.subplots(figsize=(9, 4.5), constrained_layout=True)
    styles = (("updated", "-"), ("rejected", "--"), ("corrected", ":"))
    for m, c in colours.items():
        f = data.frames[m]
        t = _seconds(data, f.stamps_ns)
        for name, ls in styles:
            ax.plot(t, getattr(f, name), color=c, ls=ls, lw=1.3, label=f"{m} {name}")
    ax.set_xlabel("time since the first image (s)")
    ax.set_ylabel("updates per image")
    ax.set_title("Updates applied, rejected and corrected")
    ax.legend(fontsize=8, ncol=2)
    return fig
