"""The health verdict of one method: ``ok``, ``warn`` or ``bad``, from the run itself.

No ground truth is needed: every check compares what the run measured with what the
filter's own model predicts, or with a property any usable run has. Each check has a
documented threshold (README, "Can I trust this run?"):

- ``rejected_updates``: updates rejected by the NIS gate (or too close to the camera)
  over all updates. Above 5 %: warn; above 20 %: bad. A correct model rejects about
  0.01 % (the gate is the 99.99 % quantile of χ²(2)).
- ``nis_high`` / ``nis_low``: the median NIS of the applied updates against the median of
  χ²(2), ``2 ln 2 ≈ 1.386``. A noise model whose σ is a factor ``k`` too small scales
  the NIS by ``k²``: the median above 3× (σ 1.7× too small): warn, above 10×: bad.
  Below 1/16 (σ 4× too large): warn (too pessimistic: safe, but the covariances are
  too large to be useful). The asymmetry is deliberate: an optimistic model rejects
  good data and lets landmarks diverge; a pessimistic one only wastes precision.
- ``nis_tail``: the share of applied updates above the 99 % quantile of χ²(2)
  (``2 ln 100 ≈ 9.21``); 1 % for a consistent model. Above 5 %: warn; above 20 %: bad.
- ``common_shift``: the innovations of one image share a common shift (the pose was
  off, the camera and pose stamps are offset, or the mount is wrong) larger than the
  declared pose noise explains: its RMS (per pixel axis) above twice the explained RMS
  and above half the pixel noise σ, ``sqrt(4 · explained² + (σpx / 2)²)``: warn. Pixel
  noise is independent between features and averages out of the image's mean
  innovation; a pose error moves every feature the same way and does not.
- ``diverged_landmarks``: landmarks that diverged or ended behind a camera that saw
  them, over all landmarks. Above 1 %: warn; above 10 %: bad.
- ``low_parallax``: landmarks whose depth σ is still above half their depth after their
  last update. Above 50 % of the updated landmarks: warn.
- ``short_tracks``: median track length under 3 images: warn (judged from 10 images).
- ``images_skipped``: images not used (pose gaps, no CameraInfo, no mount, …) over all
  images. Above 5 %: warn; above 50 %: bad.
- ``little_data``: fewer than 200 updates: too few to judge the noise model (warn).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from ratkf_cli.skips import SkipReason

__all__ = [
    "CHI2_2_MEDIAN",
    "CHI2_2_Q99",
    "LEVELS",
    "Finding",
    "Health",
    "RunFacts",
    "MethodFacts",
    "judge",
    "worst_level",
]

#: Verdict levels, best first.
LEVELS = ("ok", "warn", "bad")

# χ² with 2 degrees of freedom has the closed-form quantile −2 ln(1 − p) (equal to
# scipy.stats.chi2.ppf(p, 2), tested), which keeps scipy.stats off the run's start-up.
#: Median of χ²(2): the median NIS of a consistent filter, ≈ 1.386.
CHI2_2_MEDIAN: float = 2.0 * math.log(2.0)
#: 99 % quantile of χ²(2), ≈ 9.21: 1 % of a consistent filter's NIS lie above it.
CHI2_2_Q99: float = -2.0 * math.log(0.01)

REJECTED_WARN, REJECTED_BAD = 0.05, 0.20
NIS_MEDIAN_HIGH_WARN, NIS_MEDIAN_HIGH_BAD = 3.0 * CHI2_2_MEDIAN, 10.0 * CHI2_2_MEDIAN
NIS_MEDIAN_LOW_WARN = CHI2_2_MEDIAN / 16.0
NIS_TAIL_WARN, NIS_TAIL_BAD = 0.05, 0.20
DIVERGED_WARN, DIVERGED_BAD = 0.01, 0.10
LOW_PARALLAX_WARN = 0.5
SHORT_TRACK_IMAGES = 3.0
#: tracks are not judged short in a log of fewer images (the log is what is short)
SHORT_TRACK_MIN_IMAGES = 10
IMAGES_SKIPPED_WARN, IMAGES_SKIPPED_BAD = 0.05, 0.50
MIN_UPDATES = 200
MIN_LANDMARKS = 20
#: images with at least this many applied updates measure a common shift
COMMON_SHIFT_MIN_UPDATES = 10
COMMON_SHIFT_MIN_IMAGES = 10
#: a common shift below this fraction of the pixel noise σ is never reported
COMMON_SHIFT_FLOOR = 0.5


@dataclass(frozen=True, slots=True)
class Finding:
    """One problem found in a run.

    Attributes:
        code: stable identifier (``rejected_updates``, ``nis_high`` …).
        level: ``warn`` or ``bad``.
        message: one line: what was measured, the likely cause and the flag to change.
        value: the measured figure (a fraction, an NIS, pixels or images).
        threshold: the figure above (below, for ``nis_low``) which the finding is raised.
    """

    code: str
    level: str
    message: str
    value: float
    threshold: float

    def to_dict(self) -> dict[str, object]:
        """JSON-ready finding."""
        return {
            "code": self.code,
            "level": self.level,
            "message": self.message,
            "value": self.value,
            "threshold": self.threshold,
        }


@dataclass(frozen=True, slots=True)
class Health:
    """The verdict of one method and the findings behind it."""

    verdict: str = "ok"
    findings: tuple[Finding, ...] = ()

    def to_dict(self) -> dict[str, object]:
        """JSON-ready verdict (``--json`` ``methods[].health``)."""
        return {"verdict": self.verdict, "findings": [f.to_dict() for f in self.findings]}

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> Health:
        """The verdict back from :meth:`to_dict` (e.g. recorded in ``/diagnostics``)."""
        raw = data.get("findings", [])
        findings = tuple(
            Finding(
                str(f["code"]),
                str(f["level"]),
                str(f["message"]),
                float(f["value"]),
                float(f["threshold"]),
            )
            for f in (raw if isinstance(raw, list) else [])
            if isinstance(f, dict)
        )
        return cls(str(data.get("verdict", "ok")), findings)


def worst_level(levels: Sequence[str]) -> str:
    """The worst of ``levels`` (``ok`` when empty)."""
    return max(levels, key=LEVELS.index, default="ok")


@dataclass(frozen=True, slots=True)
class RunFacts:
    """What the whole run measured (shared by every method).

    Attributes:
        images_total: images on the camera topic.
        images_processed: images used.
        image_skips: images not used, per skip reason.
        track_length_median: median images per track (``nan`` when no track).
        pixel_sigma_px: the declared pixel noise σ, px.
    """

    images_total: int
    images_processed: int
    image_skips: Mapping[str, int] = field(default_factory=dict)
    track_length_median: float = math.nan
    pixel_sigma_px: float = 1.0


@dataclass(frozen=True, slots=True)
class MethodFacts:
    """What one method measured.

    Attributes:
        updates: applied updates.
        rejected: updates not applied (gated, or too close to the camera).
        nis_median: median NIS of the applied updates (``nan`` when none).
        nis_tail: share of applied updates with NIS above :data:`CHI2_2_Q99`.
        landmarks: landmarks created.
        bad_landmarks: landmarks diverged or ended behind a camera that saw them.
        low_parallax: share of the updated landmarks whose last depth σ is above half
            their depth (``nan`` when none was updated).
        common_shift_px: RMS per pixel axis of the common shift of one image's
            innovations, px (``nan`` when too few images measured it).
        explained_shift_px: RMS per pixel axis of the common shift the declared pose noise
            explains, px.
    """

    updates: int
    rejected: int
    nis_median: float
    nis_tail: float
    landmarks: int
    bad_landmarks: int
    low_parallax: float
    common_shift_px: float = math.nan
    explained_shift_px: float = 0.0


_MOUNT_POSE_PIXEL_TIME = (
    "a wrong camera mount (--extrinsics or /tf_static), pose noise too small "
    "(--pose-sigma), pixel noise too small (--pixel-sigma), a time offset between the "
    "camera and pose stamps, or --init-depth far from the scene depth"
)

#: image skip reasons and what addresses them
_SKIP_HINTS: dict[str, str] = {
    SkipReason.POSE_GAP: "--max-pose-gap",
    SkipReason.BEFORE_POSE_RANGE: "poses start after the images",
    SkipReason.AFTER_POSE_RANGE: "poses end before the images",
    SkipReason.BEFORE_CAMERA_INFO: "--intrinsics",
    SkipReason.NO_EXTRINSIC: "--extrinsics",
}


def _rate_finding(
    code: str, value: float, warn: float, bad: float | None, message: str
) -> Finding | None:
    if not value > warn:
        return None
    level = "bad" if bad is not None and value > bad else "warn"
    return Finding(code, level, message, value, bad if level == "bad" and bad else warn)


def _update_findings(method: MethodFacts) -> list[Finding | None]:
    """``little_data``, ``rejected_updates`` and the NIS findings (``nis_*``)."""
    found: list[Finding | None] = []
    total = method.updates + method.rejected
    if method.updates < MIN_UPDATES:
        found.append(
            Finding(
                "little_data",
                "warn",
                f"only {method.updates} updates applied: too few to judge the noise model "
                "(a longer log, more features with --max-features, or a textured scene)",
                float(method.updates),
                float(MIN_UPDATES),
            )
        )
    if total >= MIN_UPDATES:
        share = method.rejected / total
        found.append(
            _rate_finding(
                "rejected_updates",
                share,
                REJECTED_WARN,
                REJECTED_BAD,
                f"{100 * share:.1f}% of updates rejected by the NIS gate (warn above "
                f"{100 * REJECTED_WARN:.0f}%, bad above {100 * REJECTED_BAD:.0f}%): the "
                "observations disagree with the model: "
                f"{_MOUNT_POSE_PIXEL_TIME}",
            )
        )
    if method.updates >= MIN_UPDATES:
        med = method.nis_median
        found.append(
            _rate_finding(
                "nis_high",
                med,
                NIS_MEDIAN_HIGH_WARN,
                NIS_MEDIAN_HIGH_BAD,
                f"median NIS {med:.2f}, {med / CHI2_2_MEDIAN:.1f}x the {CHI2_2_MEDIAN:.2f} of "
                "chi2(2): the noise model is too optimistic: raise --pixel-sigma or "
                "--pose-sigma, or check the mount (--extrinsics) and the camera-pose timing",
            )
        )
        if med < NIS_MEDIAN_LOW_WARN:
            found.append(
                Finding(
                    "nis_low",
                    "warn",
                    f"median NIS {med:.3f}, {CHI2_2_MEDIAN / med:.0f}x below the "
                    f"{CHI2_2_MEDIAN:.2f} of chi2(2): the noise model is too pessimistic "
                    "(covariances too large): lower --pose-sigma, --pixel-sigma or "
                    "--tracker-drift",
                    med,
                    NIS_MEDIAN_LOW_WARN,
                )
            )
        found.append(
            _rate_finding(
                "nis_tail",
                method.nis_tail,
                NIS_TAIL_WARN,
                NIS_TAIL_BAD,
                f"{100 * method.nis_tail:.1f}% of applied updates above the 99% quantile of "
                f"chi2(2) (1% expected): outliers or a noise model too optimistic: "
                "raise --pixel-sigma or --pose-sigma, or check the mount (--extrinsics)",
            )
        )
    return found


def _shift_findings(method: MethodFacts, run: RunFacts) -> list[Finding | None]:
    """``common_shift``: the innovations of each image share a shift the pose noise
    does not explain."""
    found: list[Finding | None] = []
    if math.isfinite(method.common_shift_px):
        floor = COMMON_SHIFT_FLOOR * run.pixel_sigma_px
        limit = math.sqrt(4.0 * method.explained_shift_px**2 + floor**2)
        found.append(
            _rate_finding(
                "common_shift",
                method.common_shift_px,
                limit,
                None,
                f"the innovations of each image share a common shift of "
                f"{method.common_shift_px:.2f} px RMS, the declared pose noise explains "
                f"{method.explained_shift_px:.2f} px: the camera pose is worse than its "
                "noise says: raise --pose-sigma, or check the camera-pose time offset and "
                "the mount (--extrinsics)",
            )
        )
    return found


def _landmark_findings(method: MethodFacts) -> list[Finding | None]:
    """``diverged_landmarks`` and ``low_parallax``."""
    found: list[Finding | None] = []
    if method.landmarks >= MIN_LANDMARKS:
        share = method.bad_landmarks / method.landmarks
        found.append(
            _rate_finding(
                "diverged_landmarks",
                share,
                DIVERGED_WARN,
                DIVERGED_BAD,
                f"{100 * share:.1f}% of landmarks diverged or ended behind a camera that saw "
                f"them (warn above {100 * DIVERGED_WARN:.0f}%, bad above "
                f"{100 * DIVERGED_BAD:.0f}%): --init-depth far from the scene depth (the "
                "rational methods guard against it), or a wrong mount (--extrinsics)",
            )
        )
        if math.isfinite(method.low_parallax):
            found.append(
                _rate_finding(
                    "low_parallax",
                    method.low_parallax,
                    LOW_PARALLAX_WARN,
                    None,
                    f"{100 * method.low_parallax:.0f}% of landmarks still have a depth sigma "
                    "above half their depth: little parallax (pure rotation, a camera "
                    "standing still, or tracks too short): depths are not observed",
                )
            )
    return found


def _image_findings(run: RunFacts) -> list[Finding | None]:
    """``short_tracks`` and ``images_skipped``."""
    found: list[Finding | None] = []
    if (
        run.images_processed >= SHORT_TRACK_MIN_IMAGES
        and math.isfinite(run.track_length_median)
        and run.track_length_median < SHORT_TRACK_IMAGES
    ):
        found.append(
            Finding(
                "short_tracks",
                "warn",
                f"median track length {run.track_length_median:.1f} images (threshold "
                f"{SHORT_TRACK_IMAGES:.0f}): the frame rate is too low for the tracker, or "
                "motion blur: record at a higher rate or slow down",
                run.track_length_median,
                SHORT_TRACK_IMAGES,
            )
        )
    if run.images_total > 0:
        skipped = run.images_total - run.images_processed
        share = skipped / run.images_total
        reasons = sorted(run.image_skips.items(), key=lambda kv: -kv[1])
        listed = ", ".join(
            f"{n} {r}" + (f" ({_SKIP_HINTS[r]})" if r in _SKIP_HINTS else "") for r, n in reasons
        )
        found.append(
            _rate_finding(
                "images_skipped",
                share,
                IMAGES_SKIPPED_WARN,
                IMAGES_SKIPPED_BAD,
                f"{skipped} of {run.images_total} images skipped ({100 * share:.0f}%; warn "
                f"above {100 * IMAGES_SKIPPED_WARN:.0f}%, bad above "
                f"{100 * IMAGES_SKIPPED_BAD:.0f}%)" + (f": {listed}" if listed else ""),
            )
        )
    return found


def judge(method: MethodFacts, run: RunFacts) -> Health:
    """The health verdict of one method from the facts of its run (no truth needed).

    Returns:
        The worst finding's level as the verdict, and every finding.
    """
    found = [
        *_update_findings(method),
        *_shift_findings(method, run),
        *_landmark_findings(method),
        *_image_findings(run),
    ]
    findings = tuple(f for f in found if f is not None)
    return Health(worst_level([f.level for f in findings]), findings)
