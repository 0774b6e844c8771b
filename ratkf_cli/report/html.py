"""The self-contained ``index.html`` of ``ratkf report``: no script, no network.

The PNGs are embedded as ``data:`` URIs (the page stays whole when copied or mailed
alone) and written beside it as files.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ratkf_cli import __version__
from ratkf_cli.estimation.records import STATUS_DIVERGED
from ratkf_cli.health import Health
from ratkf_cli.report.data import ReportData

__all__ = ["render_html"]

_STYLE = """
body { font-family: sans-serif; margin: 2em; color: #222; max-width: 1100px; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em 0; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { text-align: center; }
td.finding { text-align: left; }
.ok { background: #d8f5d8; } .warn { background: #fff2c2; } .bad { background: #ffd0d0; }
figure { margin: 1em 0 2em 0; } img { max-width: 100%; border: 1px solid #ddd; }
code { background: #f3f3f3; padding: 0 0.2em; }
"""


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{_e(_fmt(v))}</td>" for v in row) + "</tr>" for row in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def _fmt(v: object) -> str:
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def _health_section(data: ReportData) -> str:
    parts = ["<h2>Can I trust this run?</h2>"]
    if not data.health:
        parts.append(
            "<p>No health verdict is recorded in this output (written by a ratkf without "
            "it): run it again with this version.</p>"
        )
        return "".join(parts)
    rows = []
    for method, health in data.health.items():
        rows.append(_verdict_rows(method, health))
    parts.append(
        "<table><tr><th>method</th><th>verdict</th><th>finding</th><th>value</th>"
        "<th>threshold</th></tr>" + "".join(rows) + "</table>"
    )
    parts.append(
        "<p>Each finding names its likely cause and the flag that addresses it; the README "
        "section <em>Can I trust this run?</em> explains every one.</p>"
    )
    return "".join(parts)


def _verdict_rows(method: str, health: Health) -> str:
    v = health.verdict
    if not health.findings:
        return (
            f'<tr><td>{_e(method)}</td><td class="{v}">{_e(v)}</td>'
            '<td class="finding">no finding</td><td></td><td></td></tr>'
        )
    out = []
    for i, f in enumerate(health.findings):
        first = (
            f'<td rowspan="{len(health.findings)}">{_e(method)}</td>'
            f'<td rowspan="{len(health.findings)}" class="{v}">{_e(v)}</td>'
            if i == 0
            else ""
        )
        out.append(
            f'<tr>{first}<td class="finding {f.level}"><code>{_e(f.code)}</code> '
            f"({_e(f.level)}): {_e(f.message)}</td><td>{f.value:.4g}</td>"
            f"<td>{f.threshold:.4g}</td></tr>"
        )
    return "".join(out)


def _summary_section(data: ReportData) -> str:
    run = data.run
    cfg = run.config
    rows = []
    for m, log in run.methods.items():
        ups = data.updates[m]
        applied = ups.applied
        table = log.final_map
        verdict = data.health[m].verdict if m in data.health else "(none)"
        rows.append(
            (
                m,
                len(table),
                int(applied.sum()),
                int((~applied).sum()),
                int(np.count_nonzero(applied & (ups.r < 1.0))),
                int(np.count_nonzero(table.status == STATUS_DIVERGED)),
                verdict,
            )
        )
    header = ("method", "landmarks", "updates", "rejected", "corrected", "diverged", "health")
    facts = [
        ("output", str(run.path)),
        ("input", str(run.input_path or "(not recorded)")),
        ("images processed", str(run.camera_track.stamps_ns.size)),
        ("world frame", run.world_frame or "(unknown)"),
    ]
    for key in ("init_depth_m", "pixel_sigma_px"):
        value = cfg.get("filter", {}).get(key) if isinstance(cfg.get("filter"), dict) else None
        if value is not None:
            facts.append((key, str(value)))
    if "pose_sigma" in cfg:
        facts.append(
            (
                "pose_sigma (m, deg)",
                str(cfg["pose_sigma"] or "the pose source's covariance (the default where none)"),
            )
        )
    listed = "".join(f"<tr><td>{_e(k)}</td><td>{_e(v)}</td></tr>" for k, v in facts)
    skipped = ""
    if data.skipped:
        skipped = "<h3>Skipped input messages</h3>" + _table(
            ("reason", "count"), sorted(data.skipped.items())
        )
    return f"<h2>Summary</h2><table>{listed}</table>" + _table(header, rows) + skipped


def _figure(path: Path, caption: str) -> str:
    encoded = base64.b64encode(path.read_bytes()).decode("ascii")
    return (
        f'<figure><img src="data:image/png;base64,{encoded}" alt="{_e(caption)}">'
        f"<figcaption>{_e(caption)} (<code>{_e(path.name)}</code>)</figcaption></figure>"
    )


def render_html(
    data: ReportData,
    figures: Sequence[tuple[Path, str]],
    eval_table: tuple[Sequence[str], Sequence[Sequence[object]]] | None = None,
    eval_figures: Sequence[tuple[Path, str]] = (),
) -> str:
    """The report page.

    Args:
        data: the run output's data.
        figures: ``(png, caption)`` of the report's figures.
        eval_table: ``(header, rows)`` of ``ratkf eval``'s table, with ``--truth``.
        eval_figures: ``(png, caption)`` of ``ratkf eval``'s figures, with ``--truth``.
    """
    title = f"ratkf report: {data.run.path.name}"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{_e(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        f"<p>Written by ratkf {_e(__version__)} from the run output alone (no ground "
        "truth needed for the figures below).</p>",
        _summary_section(data),
        _health_section(data),
        "<h2>Figures</h2>",
        *(_figure(p, c) for p, c in figures),
    ]
    if eval_table is not None:
        parts += ["<h2>Against the truth (ratkf eval)</h2>", _table(*eval_table)]
        parts += [_figure(p, c) for p, c in eval_figures]
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
