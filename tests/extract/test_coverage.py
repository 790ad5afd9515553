"""Coverage checks: degraded clips are flagged with their reason, runs below threshold warn."""

from __future__ import annotations

from collections import Counter

import pytest

from hrp_pipeline.extract.coverage import CoverageConfig, assess_coverage


def stats(share: float, hand: int, possible: int = 34, n_frames: int = 64, ambiguity: float | None = 0.1) -> dict:
    return {"n_frames": n_frames, "homography_share": share, "hand_labels": hand, "hand_possible": possible,
            "hand_coverage": hand / possible if possible else None, "skin_ambiguity": ambiguity,
            "forearm_mask_implausible": 0, "contact_labels": 0, "object_labels": 0, "has_contact": True}


def test_a_clip_far_below_the_run_is_flagged_with_its_reason() -> None:
    clips = [stats(1.0, 34)] * 11 + [stats(0.1, 3, ambiguity=0.9)]
    masked = [Counter()] * 11 + [Counter(hand_no_homography=28, contact_no_homography=20)]
    report = assess_coverage(clips, masked, CoverageConfig())
    assert report.degraded == [False] * 11 + [True]
    reason = report.reasons[-1]
    assert "homography on 10% of frame pairs (run median 100%)" in reason
    assert "hand labels on 9%" in reason
    assert "hand_no_homography 28" in reason and "skin colour ambiguous" in reason
    assert report.notes and "1 of 12 clips" in report.notes[0]
    # The run as a whole: 11 good clips and one bad one are above the default thresholds.
    assert report.warnings == []
    assert report.homography_share == pytest.approx((11 * 63 + 6.3) / (12 * 63))


def test_a_run_below_the_thresholds_warns() -> None:
    clips = [stats(0.3, 5)] * 4
    report = assess_coverage(clips, [Counter()] * 4, CoverageConfig())
    assert not any(report.degraded), "every clip is as bad as the run: none stands out"
    assert len(report.warnings) == 2
    assert "min_homography_share" in report.warnings[0] and "30.0%" in report.warnings[0]
    assert "min_hand_coverage" in report.warnings[1]
    assert assess_coverage(clips, [Counter()] * 4, CoverageConfig(min_homography_share=0.2,
                                                                    min_hand_coverage=0.1)).warnings == []


def test_clips_without_possible_hand_labels_do_not_count() -> None:
    report = assess_coverage([stats(1.0, 0, possible=0), stats(1.0, 30)], [Counter()] * 2, CoverageConfig())
    assert report.hand_coverage == pytest.approx(30 / 34)
    assert report.degraded == [False, False]


@pytest.mark.parametrize("field", ["min_homography_share", "min_hand_coverage", "degraded_factor"])
def test_config_validation_names_the_field(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        CoverageConfig(**{field: 1.5})
