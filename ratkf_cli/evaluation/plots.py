"""PNG plots of an evaluation (matplotlib, the ``plot`` extra, Agg backend, imported lazily).

- ``error_cdf.png``: CDF of the relative error per method (log x, %), gross threshold marked.
- ``depth_vs_update.png``: depth along the current optical axis versus update index for a
  sample of landmarks, estimate (solid) and truth (dashed), one panel per method (the
  paper's Fig. 8 style).
- ``r_histogram.png``: histogram of the applied correction coefficient r per method.
- ``map_topdown.png``: top-down (x, y) map per method, 3σ ellipses of the xy covariance
  coloured by status, true points and the camera path.
- ``nees_over_time.png``: mean and median NEES of the map snapshots over time (a run with
  ``--map-every``; otherwise of the final map's landmarks grouped by time of first
  sighting), with the χ²₃ bound, and the integrity fraction.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import PLOT_INSTALL_HINT, ConfigError, LogWriteError
from ratkf_cli.estimation.records import STATUS_DIVERGED, STATUS_LOST, STATUS_TRACKED
from ratkf_cli.evaluation.metrics import LandmarkScores, nees, nees_threshold

if TYPE_CHECKING:
    from ratkf_cli.evaluation.evaluate import EvalConfig
    from ratkf_cli.evaluation.output_log import RunOutput
    from ratkf_cli.evaluation.truth import TruthPoints

__all__ = ["PLOT_FILES", "build_figures", "require_matplotlib", "write_plots"]

PLOT_FILES = (
    "error_cdf.png",
    "depth_vs_update.png",
    "r_histogram.png",
    "map_topdown.png",
    "nees_over_time.png",
)
_STATUS_COLOURS = {
    STATUS_TRACKED: ("tracked", "#1a9e1a"),
    STATUS_LOST: ("lost", "#e69f00"),  # orange: the true points are grey
    STATUS_DIVERGED: ("diverged", "#d62020"),
}
_DPI = 110
_SAMPLE = 6
#: Larger 3σ ellipses (m, major axis) are not drawn: they would hide the map.
_MAX_ELLIPSE_M = 0.5


def require_matplotlib() -> Any:
    """Import matplotlib with the Agg backend; ``ConfigError`` if it is not installed."""
    try:
        import matplotlib
    except ImportError as err:
        raise ConfigError(
            f"--plot needs matplotlib, which is not installed: {PLOT_INSTALL_HINT}"
        ) from err
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def build_figures(
    run: RunOutput,
    truth: TruthPoints,
    scores: dict[str, LandmarkScores],
    config: EvalConfig,
) -> list[tuple[str, Any]]:
    """The figures of :data:`PLOT_FILES` as ``(file name, matplotlib Figure)`` (caller closes).

    Raises:
        ConfigError: matplotlib is not installed.
    """
    plt = require_matplotlib()
    colours = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(scores)}
    figs = [
        _error_cdf(plt, scores, colours, config.gross_error_threshold),
        _depth_vs_update(plt, run, truth, scores),
        _r_histogram(plt, run, colours),
        _map_topdown(plt, run, truth, scores, config.min_sightings),
        _nees_over_time(plt, run, truth, colours, config),
    ]
    return list(zip(PLOT_FILES, figs, strict=True))


def write_plots(
    out_dir: Path,
    run: RunOutput,
    truth: TruthPoints,
    scores: dict[str, LandmarkScores],
    config: EvalConfig,
) -> list[Path]:
    """Write the PNGs of :data:`PLOT_FILES` into ``out_dir`` (created if needed).

    Returns:
        The files written.

    Raises:
        ConfigError: matplotlib missing; LogWriteError: the directory cannot be written.
    """
    plt = require_matplotlib()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise LogWriteError(f"{out_dir}: cannot create the plot directory: {err}") from err
    written = []
    figures = build_figures(run, truth, scores, config)
    try:
        for name, fig in figures:
            path = out_dir / name
            try:
                fig.savefig(path, dpi=_DPI)
            except OSError as err:
                raise LogWriteError(f"{path}: cannot write plot: {err}") from err
            written.append(path)
    finally:
        for _, fig in figures:
            plt.close(fig)
    return written


def _error_cdf(
    plt: Any, scores: dict[str, LandmarkScores], colours: dict[str, Any], gross: float
) -> Any:
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for m, sc in scores.items():
        rel = np.sort(sc.rel_error[sc.scored]) * 100
        if rel.size == 0:
            continue
        frac = np.arange(1, rel.size + 1) / rel.size
        med = np.median(rel)
        label = f"{m} (n={rel.size}, median {med:.1f} %)"
        ax.step(np.maximum(rel, 1e-3), frac, where="post", color=colours[m], lw=2, label=label)
    ax.axvline(gross * 100, color="k", ls="--", lw=1, label=f"gross error ({gross * 100:.0f} %)")
    ax.set_xscale("log")
    ax.set_xlabel("relative error |X̂ − X| / true depth (%)")
    ax.set_ylabel("fraction of scored landmarks")
    ax.set_ylim(0, 1.01)
    ax.set_title("Landmark error CDF (final map)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    return fig


def _sample_ids(run: RunOutput, scores: dict[str, LandmarkScores]) -> NDArray[np.uint64]:
    """Landmarks scored by every method, half where a method diverged, most updates first."""
    common: NDArray[np.uint64] | None = None
    for sc in scores.values():
        ids = sc.ids[sc.scored]
        common = ids if common is None else np.intersect1d(common, ids)
    if common is None or common.size == 0:
        return np.zeros(0, dtype=np.uint64)
    diverged = np.zeros(common.size, dtype=bool)
    n_upd = np.zeros(common.size)
    for m in scores:
        t = run.methods[m].final_map
        idx = np.searchsorted(t.ids, common)
        diverged |= t.status[idx] == STATUS_DIVERGED
        n_upd = np.maximum(n_upd, t.updates[idx])
    rng = np.random.default_rng(0)
    div = common[diverged & (n_upd >= 8)]
    rest = common[~diverged & (n_upd >= 8)]
    pick = list(rng.permutation(div)[: _SAMPLE // 2])
    pick += list(rng.permutation(rest)[: _SAMPLE - len(pick)])
    return np.array(sorted(pick), dtype=np.uint64)


def _depth_vs_update(
    plt: Any, run: RunOutput, truth: TruthPoints, scores: dict[str, LandmarkScores]
) -> Any:
    methods = list(scores)
    fig, axes = plt.subplots(
        1, len(methods), figsize=(5.2 * len(methods) + 0.8, 4.8), sharey=True, squeeze=False
    )
    sample = _sample_ids(run, scores)
    cmap = plt.get_cmap("tab10")
    track = run.camera_track
    lo, hi = np.inf, -np.inf
    for ax, m in zip(axes[0], methods, strict=True):
        upd = run.methods[m].updates
        for k, lid in enumerate(sample):
            sel = np.flatnonzero(upd.landmark_ids == lid)
            if sel.size == 0:
                continue
            est = np.concatenate([upd.depth_before[sel[:1]], upd.depth_after[sel]])
            x = np.arange(est.size)
            ax.plot(x, est, "-", color=cmap(k), lw=1.8, marker=".", ms=3, label=f"id {lid}")
            ti = np.searchsorted(truth.ids, lid)
            rows, exact = track.indices(upd.stamps_ns[sel])
            q = (
                track.poses(rows)
                .inverse()
                .apply(np.tile(truth.points_w[ti], (sel.size, 1)))
                .reshape(-1, 3)
            )
            z_true = np.where(exact, q[:, 2], np.nan)
            ax.plot(x[1:], z_true, "--", color=cmap(k), lw=1.2)
            finite = est[np.isfinite(est)]
            if finite.size:
                lo, hi = min(lo, float(finite.min())), max(hi, float(finite.max()))
        ax.axhline(0, color="k", lw=0.8)
        ax.set_title(f"{m}: depth of {sample.size} landmarks")
        ax.set_xlabel("update index (0 = initial guess)")
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel("depth along the current optical axis (m)")
    if np.isfinite(lo):
        pad = 0.05 * (hi - lo + 1e-9)
        axes[0][0].set_ylim(max(lo, -20.0) - pad, min(hi, 30.0) + pad)
    handles, labels = axes[0][0].get_legend_handles_labels()
    if handles:
        from matplotlib.lines import Line2D

        handles += [
            Line2D([], [], color="k", lw=1.8, label="estimate"),
            Line2D([], [], color="k", lw=1.2, ls="--", label="truth"),
        ]
        fig.legend(handles=handles, loc="center right", fontsize=8)
    fig.suptitle("Depth estimate vs. update (cf. Féraud et al. 2011, Fig. 8); below 0 = behind")
    fig.tight_layout(rect=(0, 0, 0.86, 0.95))
    return fig


def _r_histogram(plt: Any, run: RunOutput, colours: dict[str, Any]) -> Any:
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    bins = np.linspace(0, 1, 41)
    for m, log in run.methods.items():
        r = log.updates.r[log.updates.applied]
        if r.size == 0:
            continue
        corr = float((r < 1).mean()) * 100
        ax.hist(
            r,
            bins=bins,
            histtype="step",
            lw=2,
            color=colours[m],
            label=f"{m} ({r.size} updates, {corr:.1f} % with r < 1, mean {r.mean():.3f})",
        )
    ax.set_yscale("log")
    ax.set_xlabel("applied correction coefficient r (1 = plain EKF step)")
    ax.set_ylabel("updates (log scale)")
    ax.set_title("Histogram of the rational correction r")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    return fig


def _ellipses(cov: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """3σ ellipse widths, heights (m) and angles (deg) of ``(N, 2, 2)`` covariances."""
    lam, vec = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, 1, 2)))
    lam = np.maximum(lam, 0.0)
    major = vec[:, :, 1]
    ang = np.degrees(np.arctan2(major[:, 1], major[:, 0]))
    return 6 * np.sqrt(lam[:, 1]), 6 * np.sqrt(lam[:, 0]), ang


def _map_topdown(
    plt: Any,
    run: RunOutput,
    truth: TruthPoints,
    scores: dict[str, LandmarkScores],
    min_sightings: int,
) -> Any:
    from matplotlib.collections import EllipseCollection
    from matplotlib.lines import Line2D

    methods = list(scores)
    tp = truth.points_w[truth.valid]
    cam = run.camera_track.positions
    ref = np.concatenate([tp[:, :2], cam[:, :2]]) if tp.size else cam[:, :2]
    lo, hi = ref.min(axis=0) - 0.5, ref.max(axis=0) + 0.5
    span = hi - lo
    width = 11.0
    panel_h = max(2.0, min(6.0, width * span[1] / max(span[0], 1e-9))) + 0.9
    fig, axes = plt.subplots(
        len(methods), 1, figsize=(width, panel_h * len(methods) + 0.9), squeeze=False
    )
    for ax, m in zip(axes[:, 0], methods, strict=True):
        t, sc = run.methods[m].final_map, scores[m]
        show = sc.eligible
        xy = t.positions_xyz[show, :2]
        w, h, a = _ellipses(t.covariances[show][:, :2, :2])
        small = w <= _MAX_ELLIPSE_M
        colours = np.array([_STATUS_COLOURS.get(int(s), ("?", "m"))[1] for s in t.status[show]])
        if tp.size:
            ax.scatter(tp[:, 0], tp[:, 1], s=3, c="k", alpha=0.4, lw=0)
        ax.add_collection(
            EllipseCollection(
                w[small],
                h[small],
                a[small],
                units="xy",
                offsets=xy[small],
                offset_transform=ax.transData,
                facecolors="none",
                edgecolors=list(colours[small]),
                linewidths=0.7,
                alpha=0.8,
            )
        )
        ax.scatter(xy[:, 0], xy[:, 1], s=6, c=list(colours), lw=0)
        ax.plot(cam[:, 0], cam[:, 1], "b-", lw=2)
        outside = int(((xy < lo) | (xy > hi)).any(axis=1).sum())
        n_div = int((t.status[show] == STATUS_DIVERGED).sum())
        n_div_all = int((t.status == STATUS_DIVERGED).sum())
        # the eval table counts every landmark of the map; this panel only those shown
        ax.set_title(
            f"{m}: {int(show.sum())} of {t.ids.size} landmarks shown (≥ {min_sightings} "
            f"sightings), {n_div} of them diverged ({n_div_all} of all {t.ids.size}); "
            f"{outside} off the plot; ellipses where 3σ < {_MAX_ELLIPSE_M:g} m "
            f"({int(small.sum())})",
            fontsize=9,
        )
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_ylabel(f"y ({run.world_frame or 'world'}), m")
        ax.grid(True, alpha=0.3)
    axes[-1][0].set_xlabel(f"x ({run.world_frame or 'world'}), m")
    handles = [
        Line2D([], [], color=c, lw=2, label=f"{n} (3σ xy ellipse)")
        for n, c in _STATUS_COLOURS.values()
    ]
    handles += [
        Line2D([], [], color="k", marker=".", ls="", alpha=0.4, label="true points (grey)"),
        Line2D([], [], color="b", lw=2, label="camera path"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=9)
    fig.suptitle("Top-down map of the final estimates (landmarks with enough sightings)")
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    return fig


def _nees_series(
    snapshots: Sequence[tuple[int, Any]], truth: TruthPoints, min_sightings: int, bound: float
) -> NDArray[np.float64]:
    """``(K, 4)``: time (s), mean NEES, median NEES, integrity fraction per map snapshot."""
    rows = []
    for stamp, t in snapshots:
        idx = np.clip(np.searchsorted(truth.ids, t.ids), 0, max(truth.ids.size - 1, 0))
        ok = (truth.ids[idx] == t.ids) & (t.sightings >= min_sightings)
        ok &= truth.valid[idx]
        if not ok.any():
            continue
        ne = nees(t.positions_xyz[ok] - truth.points_w[idx[ok]], t.covariances[ok])
        with np.errstate(over="ignore", invalid="ignore"):
            rows.append((stamp / 1e9, np.mean(ne), np.median(ne), np.mean(ne <= bound)))
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


#: Fewer map snapshots than this (a run without ``--map-every``: the final map only):
#: the NEES over time is that of the final map's landmarks by time of first sighting.
_MIN_SNAPSHOTS = 3
_FIRST_SIGHTING_BINS = 40


def _by_first_sighting(table: Any) -> list[tuple[int, Any]]:
    """The final map's landmarks in up to 40 groups of first-sighting time: ``(the group's
    latest first sighting (ns), its rows)``, as :func:`_nees_series` takes snapshots."""
    n = len(table)
    if n == 0:
        return []
    order = np.argsort(table.first_stamp_ns, kind="stable")
    groups = []
    for rows in np.array_split(order, min(_FIRST_SIGHTING_BINS, n)):
        part = type(table)(*(getattr(table, f)[rows] for f in table.__slots__))
        groups.append((int(part.first_stamp_ns.max()), part))
    return groups


def _nees_over_time(
    plt: Any, run: RunOutput, truth: TruthPoints, colours: dict[str, Any], config: EvalConfig
) -> Any:
    bound = nees_threshold(config.integrity_probability)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7.5, 6.4), sharex=True)
    t0 = run.camera_track.stamps_ns[0] / 1e9 if run.camera_track.stamps_ns.size else 0.0
    by_first_sighting = all(len(log.snapshots) < _MIN_SNAPSHOTS for log in run.methods.values())
    for m, log in run.methods.items():
        series = _by_first_sighting(log.final_map) if by_first_sighting else log.snapshots
        s = _nees_series(series, truth, config.min_sightings, bound)
        if s.size == 0:
            continue
        x = s[:, 0] - t0
        ax.plot(x, s[:, 1], "-o", color=colours[m], ms=3, label=f"{m} mean (ANEES)")
        ax.plot(x, s[:, 2], "--s", color=colours[m], ms=3, label=f"{m} median")
        ax2.plot(x, 100 * s[:, 3], "-o", color=colours[m], ms=3, label=m)
    ax.axhline(3, color="k", lw=1, label="3 (consistent mean)")
    p = config.integrity_probability * 100
    ax.axhline(bound, color="k", ls=":", lw=1, label=f"χ²₃ {p:.1f} % bound ({bound:.1f})")
    ax.set_yscale("log")
    ax.set_ylabel("NEES of the map (log)")
    ax.set_title(f"Consistency over time (landmarks with ≥ {config.min_sightings} sightings)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    ax2.axhline(p, color="#d62020", ls="--", lw=1.2, label=f"{p:.1f} % target", zorder=3)
    ax2.set_ylim(0, 105)  # a target of 99.7 % on an axis ending at 100 hid in the frame
    ax2.set_ylabel("NEES ≤ bound (%)")
    ax2.set_xlabel(
        "first sighting, time since the first image (s): final estimates"
        if by_first_sighting
        else "time since the first image (s)"
    )
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    return fig
