"""``ratkf report``: PNGs and a self-contained ``index.html`` from any run output.

No ground truth is needed: the report shows the run's own health verdicts and findings
and six figures (:data:`~ratkf_cli.report.figures.FIGURE_FILES`). With a truth source it
adds ``ratkf eval``'s table and figures.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ratkf_cli.atomic import write_atomic
from ratkf_cli.errors import LogWriteError
from ratkf_cli.report.data import ReportData, read_report_data

__all__ = ["ReportConfig", "ReportSummary", "write_report"]

_CAPTIONS = {
    "map_sigma.png": "Top-down final map, landmarks coloured by depth σ, and the camera path",
    "sigma_over_depth.png": "Depth σ / depth after each landmark's last update",
    "track_lengths.png": "Images per track",
    "r_histogram.png": "Applied correction coefficient r",
    "nis_over_time.png": "NIS of the applied updates over time against χ²(2)",
    "updates_over_time.png": "Updates applied, rejected and corrected per image",
}
_DPI = 100


@dataclass(frozen=True, slots=True)
class ReportConfig:
    """What to report on and where.

    Attributes:
        output_path: a ``ratkf run`` output MCAP.
        out_dir: directory for the PNGs and ``index.html`` (created).
        truth_path: a truth source as ``ratkf eval --truth`` takes, or ``None``.
    """

    output_path: Path
    out_dir: Path
    truth_path: Path | None = None


@dataclass(frozen=True, slots=True)
class ReportSummary:
    """What :func:`write_report` wrote.

    Attributes:
        index: the ``index.html``.
        figures: every PNG written (the eval ones included).
        data: what was read from the output.
    """

    index: Path
    figures: tuple[Path, ...]
    data: ReportData


def write_report(config: ReportConfig) -> ReportSummary:
    """Read ``config.output_path`` and write the report into ``config.out_dir``.

    Raises:
        EvalError: the output is unreadable or not a ratkf output; TruthSourceError: a bad
        truth; ConfigError: matplotlib is missing; LogWriteError: the directory cannot be
        written.
    """
    from ratkf_cli.evaluation.plots import require_matplotlib
    from ratkf_cli.report.figures import build_figures
    from ratkf_cli.report.html import render_html

    plt = require_matplotlib()
    data = read_report_data(config.output_path)
    eval_table = None
    eval_figures: list[tuple[Path, str]] = []
    try:
        config.out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise LogWriteError(f"{config.out_dir}: cannot create the report directory: {err}") from err
    if config.truth_path is not None:
        from ratkf_cli.evaluation import EvalConfig, evaluate

        report = evaluate(
            EvalConfig(
                output_path=config.output_path,
                truth_path=config.truth_path,
                plot_dir=config.out_dir / "eval",
            )
        )
        eval_table = report.table_rows()
        eval_figures = [(p, f"ratkf eval: {p.stem.replace('_', ' ')}") for p in report.plots]
    written = []
    figures = build_figures(plt, data)
    try:
        for name, fig in figures:
            path = config.out_dir / name
            try:
                fig.savefig(path, dpi=_DPI)
            except OSError as err:
                raise LogWriteError(f"{path}: cannot write figure: {err}") from err
            written.append(path)
    finally:
        for _, fig in figures:
            plt.close(fig)
    page = render_html(data, [(p, _CAPTIONS[p.name]) for p in written], eval_table, eval_figures)
    index = config.out_dir / "index.html"
    try:
        write_atomic(index, page)
    except OSError as err:
        raise LogWriteError(f"{index}: cannot write the report: {err}") from err
    return ReportSummary(index, tuple(written) + tuple(p for p, _ in eval_figures), data)
