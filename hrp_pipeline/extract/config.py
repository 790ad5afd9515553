"""Typed params of the ``extract`` stage (the ``extract`` section and ``future_offset``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from hrp_pipeline.config import FUTURE_OFFSET, check_future_offset, from_mapping, section_with_top_level
from hrp_pipeline.extract.coverage import CoverageConfig
from hrp_pipeline.extract.homography import HomographyConfig

CONTACT_LABEL_FRAMES = ("before_contact", "all")
SAMPLE_FRAMES = ("labelled", "all")


@dataclass(frozen=True)
class ExtractConfig:
    future_offset: int = FUTURE_OFFSET  # k: the hand label of frame t is the wrist at t + k
    contact_modes: int = 5  # GMM components of the contact label
    min_contact_points: int = 10  # fewer contact points (at j, or inside frame t): contact masked
    contact_search_frames: int = 5  # a graze at j: take the points from up to this many frames later
    smoothing_window: int = 7  # Savitzky-Golay window (frames, odd) for hand tracks
    smoothing_polyorder: int = 2
    max_wrist_jump: float = 0.05  # a wrist this far (share of the width) from its neighbours' median: dropped
    contact_label_frames: str = "before_contact"  # frames t that get a contact label: t < j, or all
    sample_frames: str = "labelled"  # rows for frames with at least one label, or every frame
    frame_stride: int = 1  # take every n-th frame of a clip as a sample
    rows_per_shard: int = 50_000
    workers: int = 2
    seed: int = 0  # GMM initialisation
    homography: HomographyConfig = field(default_factory=HomographyConfig)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)

    #: The params.yaml keys this stage reads (dvc.yaml lists exactly these).
    PARAMS: ClassVar[tuple[str, ...]] = ("extract", "future_offset")

    def __post_init__(self) -> None:
        check_future_offset(self.future_offset)
        if self.contact_modes < 1:
            raise ValueError(f"contact_modes must be >= 1, got {self.contact_modes}")
        if self.min_contact_points < self.contact_modes:
            raise ValueError("min_contact_points must be >= contact_modes")
        if self.smoothing_window % 2 == 0 or self.smoothing_window <= self.smoothing_polyorder:
            raise ValueError("smoothing_window must be odd and > smoothing_polyorder")
        if self.contact_label_frames not in CONTACT_LABEL_FRAMES:
            raise ValueError(f"contact_label_frames must be one of {', '.join(CONTACT_LABEL_FRAMES)}")
        if self.sample_frames not in SAMPLE_FRAMES:
            raise ValueError(f"sample_frames must be one of {', '.join(SAMPLE_FRAMES)}")
        if not 0 < self.max_wrist_jump <= 1:
            raise ValueError(f"max_wrist_jump must be in (0, 1], got {self.max_wrist_jump}")
        if self.contact_search_frames < 0:
            raise ValueError(f"contact_search_frames must be >= 0, got {self.contact_search_frames}")
        for name in ("frame_stride", "rows_per_shard", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> ExtractConfig:
        return from_mapping(cls, section_with_top_level(params, "extract", "future_offset"), "extract")
