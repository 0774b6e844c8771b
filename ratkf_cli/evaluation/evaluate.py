"""``ratkf eval`` as one library call: read the output, get the truth, score, plot."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ratkf_cli.errors import ConfigError
from ratkf_cli.evaluation.errors import TruthSourceError
from ratkf_cli.evaluation.gap import REFERENCE_METHOD, GapToBatch, gap_to_batch
from ratkf_cli.evaluation.metrics import (
    GROSS_ERROR_THRESHOLD,
    INTEGRITY_PROBABILITY,
    LandmarkScores,
    MethodMetrics,
    nees_threshold,
    score_landmarks,
    summarise,
)
from ratkf_cli.evaluation.output_log import RunOutput, read_run_output
from ratkf_cli.evaluation.truth import (
    EDGE_JUMP,
    EDGE_RADIUS_PX,
    Sightings,
    TruthPoints,
    camera_model_from_log,
    depth_truth,
    points_truth,
    scene_truth,
)
from ratkf_cli.evaluation.tum_truth import is_tum_folder, tum_depth_truth

__all__ = [
    "EVAL_SCHEMA",
    "EVAL_SCHEMA_VERSION",
    "EvalConfig",
    "EvalReport",
    "evaluate",
    "report_json",
    "truth_kind",
]

EVAL_SCHEMA = "ratkf-eval"
EVAL_SCHEMA_VERSION = 1
_SIM_SCHEMA = "ratkf-simulate-truth"

#: Largest gap between a first sighting and its depth image (``--truth-max-dt``), s; a
#: TUM folder has its own (:data:`ratkf_cli.evaluation.tum_truth.TUM_MAX_DT_S`).
DEPTH_MAX_DT_S = 0.005


@dataclass(frozen=True, slots=True)
class EvalConfig:
    """Everything :func:`evaluate` needs.

    Attributes:
        output_path: the ``ratkf run`` output MCAP.
        truth_path: a ``*.truth.json`` (scene truth), a log with a depth topic, or a
            ``.csv`` / ``.json`` file of known points (see :func:`truth_kind`).
        methods: methods to score; all of the output when empty.
        min_sightings: landmarks seen fewer times are not scored.
        plot_dir: write the PNGs there (needs matplotlib), or ``None``.
        truth_depth_topic: the depth topic when the truth log has several.
        depth_max_dt_s: largest gap between a first stamp and its depth image, s;
            ``None``: :data:`DEPTH_MAX_DT_S`, 20 ms for a TUM folder.
        depth_interpolation: ``nearest`` or ``bilinear``.
        match_radius_m: points truth: largest distance from the first ray, m.
        gross_error_threshold: relative error of a gross error.
        integrity_probability: χ²₃ probability of the NEES bound.
        truth_pose: scene truth only: ``true`` (simulator pose) or ``run`` (the run's camera
            pose, as the depth and points truths always use).
        edge_radius_px: scene and depth truths: half side of the support around each first
            pixel tested for a depth edge, px (0: no test); such a landmark has no truth
            (``depth_edge``). The points truth has no depth around a pixel: no test.
        edge_jump: relative depth jump between adjacent support pixels of a depth edge.
    """

    output_path: Path
    truth_path: Path
    methods: tuple[str, ...] = ()
    min_sightings: int = 6
    plot_dir: Path | None = None
    truth_depth_topic: str | None = None
    depth_max_dt_s: float | None = None
    depth_interpolation: str = "nearest"
    match_radius_m: float = 0.05
    gross_error_threshold: float = GROSS_ERROR_THRESHOLD
    integrity_probability: float = INTEGRITY_PROBABILITY
    truth_pose: str = "true"
    edge_radius_px: int = EDGE_RADIUS_PX
    edge_jump: float = EDGE_JUMP

    def __post_init__(self) -> None:
        if self.edge_radius_px < 0:
            raise ConfigError(f"--edge-radius must be >= 0 px, got {self.edge_radius_px!r}")
        if not (math.isfinite(self.edge_jump) and self.edge_jump > 0):
            raise ConfigError(f"--edge-jump must be > 0, got {self.edge_jump!r}")
        if self.truth_pose not in ("true", "run"):
            raise ConfigError(f"--truth-pose must be true or run, got {self.truth_pose!r}")
        if self.min_sightings < 1:
            raise ConfigError(f"--min-sightings must be at least 1, got {self.min_sightings!r}")
        dt = self.depth_max_dt_s
        if dt is not None and not (math.isfinite(dt) and dt >= 0):
            raise ConfigError(f"--truth-max-dt must be >= 0 s, got {self.depth_max_dt_s!r}")
        if self.depth_interpolation not in ("nearest", "bilinear"):
            raise ConfigError(
                f"depth interpolation must be nearest or bilinear, got {self.depth_interpolation!r}"
            )
        if not (math.isfinite(self.match_radius_m) and self.match_radius_m > 0):
            raise ConfigError(f"--match-radius must be > 0 m, got {self.match_radius_m!r}")
        if not 0 < self.integrity_probability < 1:
            raise ConfigError(
                f"integrity probability must be in (0, 1), got {self.integrity_probability!r}"
            )


@dataclass(frozen=True, slots=True, eq=False)
class EvalReport:
    """Result of :func:`evaluate`.

    Attributes:
        config: the configuration.
        truth: the truth points (union of the methods' landmarks).
        metrics: per method, in output order.
        scores: per method, the per-landmark scores of the final map.
        plots: PNG files written.
        notes: remarks on the truth (e.g. the camera pose that places it).
        gaps: per method other than ``batch``, its gap to ``batch`` (empty when the run
            has no ``batch``; :mod:`ratkf_cli.evaluation.gap`).
    """

    config: EvalConfig
    truth: TruthPoints
    metrics: tuple[MethodMetrics, ...]
    scores: dict[str, LandmarkScores] = field(default_factory=dict)
    plots: tuple[Path, ...] = ()
    notes: tuple[str, ...] = ()
    gaps: dict[str, GapToBatch] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` document (stable keys, documented in ``formats/README.md``)."""
        c = self.config
        return {
            "schema": EVAL_SCHEMA,
            "schema_version": EVAL_SCHEMA_VERSION,
            "output": str(c.output_path),
            "truth": {
                "kind": self.truth.kind,
                "source": self.truth.source,
                "camera_pose": self.truth.camera_pose,
                "detail": self.truth.detail,
            },
            "min_sightings": c.min_sightings,
            "depth_edge": {"radius_px": c.edge_radius_px, "jump": c.edge_jump},
            "gross_error_threshold": c.gross_error_threshold,
            "integrity_probability": c.integrity_probability,
            "nees_threshold": nees_threshold(c.integrity_probability),
            "methods": [self._method_dict(m) for m in self.metrics],
            "plots": [str(p) for p in self.plots],
            "notes": list(self.notes),
        }

    def _method_dict(self, m: MethodMetrics) -> dict[str, Any]:
        out = m.to_dict()
        gap = self.gaps.get(m.method)
        out["gap_to_batch"] = None if gap is None else gap.to_dict()
        return out

    def table_rows(self) -> tuple[tuple[str, ...], list[tuple[object, ...]]]:
        """Header and rows of the terminal table (errors in cm and %)."""

        def pct(v: float | None) -> object:
            return "-" if v is None else f"{100 * v:.1f}"

        def cm(v: float | None) -> object:
            return "-" if v is None else f"{100 * v:.1f}"

        def num(v: float | None) -> object:
            return "-" if v is None else (f"{v:.3g}" if abs(v) < 1e5 else f"{v:.2e}")

        header: tuple[str, ...] = (
            "method",
            "landmarks",
            "scored",
            "med cm",
            "p90 cm",
            "med %",
            "p90 %",
            "gross %",
            "diverged",
            "behind",
            "integ %",
            "ANEES",
            "q4/q1",
            "corr %",
            "mean r",
        )
        rows: list[tuple[object, ...]] = [
            (
                m.method,
                m.landmarks,
                m.scored,
                cm(m.median_error_m),
                cm(m.p90_error_m),
                pct(m.median_rel_error),
                pct(m.p90_rel_error),
                pct(m.gross_error_rate),
                m.diverged,
                m.behind_camera,
                pct(m.integrity),
                num(m.anees),
                "-" if m.nees_rise is None else f"{m.nees_rise:.2f}",
                pct(m.correction_rate),
                "-" if m.mean_r is None else f"{m.mean_r:.3f}",
            )
            for m in self.metrics
        ]
        if self.gaps:  # the gap to the offline optimum (issue 20)
            header = (*header, "err/batch", "p90 err/b", "σ to batch")

            def ratio(v: float | None) -> object:
                return "-" if v is None else f"{v:.2f}"

            rows = [
                (
                    *row,
                    *(
                        (
                            ratio(g.median_error_ratio),
                            ratio(g.p90_error_ratio),
                            ratio(g.median_sigma_distance),
                        )
                        if (g := self.gaps.get(m.method)) is not None
                        else ("ref" if m.method == REFERENCE_METHOD else "-", "-", "-")
                    ),
                )
                for row, m in zip(rows, self.metrics, strict=True)
            ]
        return header, rows


def truth_kind(path: Path) -> str:
    """``scene``, ``points`` or ``depth`` for a ``--truth`` path.

    A ``.json`` file holding a ``ratkf-simulate-truth`` document (any ``*.truth.json``) is the
    scene truth; another ``.json`` or a ``.csv`` is a points file; anything else (an MCAP, a
    bag file or directory) is a log with a depth topic.

    Raises:
        TruthSourceError: the path does not exist.
    """
    if not path.exists():
        raise TruthSourceError(f"{path}: truth source not found")
    name = path.name.lower()
    if name.endswith(".truth.json"):
        return "scene"
    if path.is_file() and path.suffix.lower() == ".json":
        try:
            with path.open("rb") as f:
                head = f.read(4096).decode("utf-8", "replace")
        except OSError as err:
            raise TruthSourceError(f"{path}: cannot read: {err}") from err
        return "scene" if _SIM_SCHEMA in head else "points"
    if path.is_file() and path.suffix.lower() == ".csv":
        return "points"
    return "depth"


def _sightings(run: RunOutput) -> Sightings:
    """Union of the methods' landmarks (every method sees the same tracks)."""
    ids = np.concatenate([m.final_map.ids for m in run.methods.values()])
    ns = np.concatenate([m.final_map.first_stamp_ns for m in run.methods.values()])
    uv = np.concatenate([m.final_map.first_uv for m in run.methods.values()]).astype(np.float64)
    uniq, first = np.unique(ids, return_index=True)
    return Sightings(uniq, ns[first], uv[first].reshape(-1, 2))


def _truth(config: EvalConfig, run: RunOutput, s: Sightings) -> TruthPoints:
    kind = truth_kind(config.truth_path)
    camera_topic = run.config.get("camera_topic") if isinstance(run.config, dict) else None
    if kind == "scene":
        return scene_truth(
            config.truth_path,
            s,
            run.camera_track,
            config.truth_pose,
            edge_radius_px=config.edge_radius_px,
            edge_jump=config.edge_jump,
        )
    if kind == "depth" and is_tum_folder(config.truth_path):
        return tum_depth_truth(
            config.truth_path,
            s,
            run,
            max_dt_s=config.depth_max_dt_s,
            depth_topic=config.truth_depth_topic,
            interpolation=config.depth_interpolation,
            edge_radius_px=config.edge_radius_px,
            edge_jump=config.edge_jump,
        )
    if kind == "depth":
        return depth_truth(
            config.truth_path,
            s,
            run.camera_track,
            depth_topic=config.truth_depth_topic,
            camera_topic=camera_topic,
            max_dt_ns=int(round(_or(config.depth_max_dt_s, DEPTH_MAX_DT_S) * 1e9)),
            interpolation=config.depth_interpolation,
            edge_radius_px=config.edge_radius_px,
            edge_jump=config.edge_jump,
        )
    camera = run.camera_model
    if camera is None:
        if run.input_path is None or not run.input_path.exists():
            raise TruthSourceError(
                f"{config.output_path}: points truth needs the camera model, but the output has "
                f"no CameraInfo (run without --no-copy-input) and the input log "
                f"{str(run.input_path)!r} is not found"
            )
        camera = camera_model_from_log(run.input_path, camera_topic)
    return points_truth(
        config.truth_path, s, run.camera_track, camera, match_radius_m=config.match_radius_m
    )


def evaluate(config: EvalConfig) -> EvalReport:
    """Score a ``ratkf run`` output against a truth source.

    Args:
        config: what to score against what.

    Returns:
        Metrics per method (and the PNGs when ``config.plot_dir`` is set).

    Raises:
        EvalError: the output is unreadable or lacks what is needed; TruthSourceError: the
        truth is missing, malformed or does not cover the run; ConfigError: bad options or
        matplotlib missing for plots.
    """
    if config.plot_dir is not None:
        from ratkf_cli.evaluation.plots import require_matplotlib

        require_matplotlib()
    run = read_run_output(config.output_path, config.methods)
    s = _sightings(run)
    truth = _truth(config, run, s)
    scores: dict[str, LandmarkScores] = {}
    metrics = []
    for name, m in run.methods.items():
        sc = score_landmarks(m.final_map, truth, run.camera_track, config.min_sightings)
        scores[name] = sc
        metrics.append(
            summarise(
                name,
                m.final_map,
                sc,
                m.updates,
                gross_threshold=config.gross_error_threshold,
                integrity_probability=config.integrity_probability,
            )
        )
    gaps: dict[str, GapToBatch] = {}
    ref = run.methods.get(REFERENCE_METHOD)
    if ref is not None:
        ref_scores = scores[REFERENCE_METHOD]
        for name, m in run.methods.items():
            if name == REFERENCE_METHOD:
                continue
            gaps[name] = gap_to_batch(
                m.final_map,
                ref.final_map,
                method=name,
                min_sightings=config.min_sightings,
                error_m=scores[name].error_m,
                batch_error_m=ref_scores.error_m,
                scored=scores[name].scored,
                batch_scored=ref_scores.scored,
            )
    notes = [truth.detail]
    if truth.camera_pose == "run":
        notes.append(
            "the run's camera pose places the truth: its error at the first image moves the "
            "truth (and drift before it is not counted)"
        )
    plots: tuple[Path, ...] = ()
    if config.plot_dir is not None:
        from ratkf_cli.evaluation.plots import write_plots

        plots = tuple(write_plots(config.plot_dir, run, truth, scores, config))
    return EvalReport(config, truth, tuple(metrics), scores, plots, tuple(notes), gaps)


def report_json(report: EvalReport) -> str:
    """The report as indented JSON text."""
    return json.dumps(report.to_dict(), indent=2, allow_nan=False)


def _or(value: float | None, default: float) -> float:
    return default if value is None else value
