"""Say when labels degrade: per-clip quality, clips far below the run, and the run's thresholds.

On real footage labels do not fail loudly: a clip whose homographies all fail simply gets no
labels. ``extract`` therefore records, per clip (``data/labels/clips.parquet``), the share of
consecutive frame pairs with a homography and the coverage of each label, and:

- flags a clip as **degraded** when its homography share or its hand-label coverage is below
  ``degraded_factor`` times the run's median, with the reason in words: the value against the run's, the most
  frequent reasons its labels were masked, and how ambiguous the clip's skin colour was;
- warns at the end of the run when the run as a whole falls below ``min_homography_share`` (of
  all frame pairs) or ``min_hand_coverage`` (hand labels over the frames that could have one);
  ``hrp-pipeline extract --strict`` makes that an error.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Annotated

import numpy as np

from hrp_pipeline.config import SHARE, section


__all__ = ["CoverageConfig", "CoverageReport", "assess_coverage", "pooled_homography_share"]


@section
class CoverageConfig:
    """Thresholds of the coverage checks (``params.yaml``: ``extract.coverage``)."""

    min_homography_share: Annotated[float, SHARE] = 0.9  # of all consecutive frame pairs in the run (and per clip)
    min_hand_coverage: Annotated[float, SHARE] = 0.5  # hand labels / frames t with t + k inside their clip
    degraded_factor: Annotated[float, SHARE] = 0.5  # a clip below this x the run's median is degraded


@dataclass
class CoverageReport:
    """What :func:`assess_coverage` found: per-clip flags and the run's warnings."""

    degraded: list[bool]
    reasons: list[str]
    homography_share: float  # over all consecutive frame pairs of the run
    hand_coverage: float | None  # over all frames that could have a hand label
    median_homography_share: float
    median_hand_coverage: float | None
    warnings: list[str]  # the run is below a threshold (``--strict``: an error)
    notes: list[str]  # worth a look, not an error (degraded clips)

    def as_dict(self, clip_ids: list[str]) -> dict:
        return {
            "homography_share": self.homography_share,
            "hand_coverage": self.hand_coverage,
            "clip_median_homography_share": self.median_homography_share,
            "clip_median_hand_coverage": self.median_hand_coverage,
            "n_degraded_clips": int(sum(self.degraded)),
            "degraded_clips": {c: r for c, d, r in zip(clip_ids, self.degraded, self.reasons) if d},
            "warnings": self.warnings,
            "notes": self.notes,
        }


def _reason(stats: dict, masked: Counter, why: list[str]) -> str:
    parts = list(why)
    # hand_past_clip_end is the same in every clip (the last future_offset frames): not a reason.
    top = [f"{name} {count}" for name, count in masked.most_common() if name != "hand_past_clip_end"][:3]
    if top:
        parts.append("most masked: " + ", ".join(top))
    if stats.get("skin_ambiguity") is not None and stats["skin_ambiguity"] >= 0.5:
        parts.append(f"skin colour ambiguous ({stats['skin_ambiguity']:.0%} of the background is skin-coloured)")
    elif stats.get("hand_coverage") is None and stats.get("skin_ambiguity") is None:
        parts.append("no hand detected")
    if stats.get("forearm_mask_implausible"):
        parts.append(f"forearm mask implausible in {stats['forearm_mask_implausible']} frames")
    return "; ".join(parts)


def pooled_homography_share(stats: list[dict]) -> float | None:
    """Share of all consecutive frame pairs of these clips (``ClipLabels.stats``) with a homography; None without pairs."""
    pairs = np.array([max(0, s["n_frames"] - 1) for s in stats], float)
    shares = np.array([s["homography_share"] for s in stats], float)
    return float((shares * pairs).sum() / pairs.sum()) if pairs.sum() else None


def assess_coverage(stats: list[dict], masked: list[Counter], config: CoverageConfig) -> CoverageReport:
    """Flag degraded clips and check the run's thresholds.

    ``stats[i]`` is clip ``i``'s :attr:`~hrp_pipeline.extract.labels.ClipLabels.stats`;
    ``masked[i]`` its masking reasons (reason -> count).
    """
    shares = np.array([s["homography_share"] for s in stats], float)
    covered = [s["hand_coverage"] for s in stats]
    run_share = pooled_homography_share(stats)
    if run_share is None:  # no frame pairs at all: no homography failed
        run_share = 1.0
    possible = sum(s["hand_possible"] for s in stats)
    run_hand = sum(s["hand_labels"] for s in stats) / possible if possible else None
    median_share = float(np.median(shares)) if len(shares) else 1.0
    defined = [c for c in covered if c is not None]
    median_hand = float(np.median(defined)) if defined else None

    degraded, reasons = [], []
    for s, m in zip(stats, masked):
        why = []
        if s["homography_share"] < config.degraded_factor * median_share:
            why.append(f"homography on {s['homography_share']:.0%} of frame pairs (run median {median_share:.0%})")
        if median_hand is not None and s["hand_coverage"] is not None and \
                s["hand_coverage"] < config.degraded_factor * median_hand:
            why.append(f"hand labels on {s['hand_coverage']:.0%} of frames (run median {median_hand:.0%})")
        degraded.append(bool(why))
        reasons.append(_reason(s, m, why) if why else "")

    warnings = []
    if run_share < config.min_homography_share:
        warnings.append(f"only {run_share:.1%} of consecutive frame pairs have a homography (threshold "
                        f"extract.coverage.min_homography_share = {config.min_homography_share:.0%}): labels "
                        "that need one are masked")
    if run_hand is not None and run_hand < config.min_hand_coverage:
        warnings.append(f"hand labels on only {run_hand:.1%} of the frames that could have one (threshold "
                        f"extract.coverage.min_hand_coverage = {config.min_hand_coverage:.0%})")
    notes = []
    if any(degraded):
        notes.append(f"{sum(degraded)} of {len(stats)} clips are far below the run's typical values "
                        "(listed in metrics/labels.json under degraded_clips; draw them with "
                        "`hrp-pipeline show-labels --worst 4`)")
    return CoverageReport(degraded, reasons, run_share, run_hand, median_share, median_hand, warnings, notes)

