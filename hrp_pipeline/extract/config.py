"""Typed params of the ``extract`` stage (the ``extract`` section and ``future_offset``)."""

from __future__ import annotations

from dataclasses import field
from typing import Annotated, ClassVar

from hrp_pipeline.config import FUTURE_OFFSET, FutureOffset, Params, at_least, from_mapping, one_of, section, within
from hrp_pipeline.extract.coverage import CoverageConfig
from hrp_pipeline.extract.homography import HomographyConfig

CONTACT_LABEL_FRAMES = ("before_contact", "all")
SAMPLE_FRAMES = ("labelled", "all")


@section
class ExtractConfig:
    future_offset: FutureOffset = FUTURE_OFFSET  # k: the hand label of frame t is the wrist at t + k
    contact_modes: Annotated[int, at_least(1)] = 5  # GMM components of the contact label
    min_contact_points: int = 10  # fewer contact points (at j, or inside frame t): contact masked
    contact_search_frames: Annotated[int, at_least(0)] = 5  # a graze at j: take the points from up to this many frames later
    smoothing_window: int = 7  # Savitzky-Golay window (frames, odd) for hand tracks
    smoothing_polyorder: Annotated[int, at_least(0)] = 2
    max_wrist_jump: Annotated[float, within(0, 1)] = 0.05  # a wrist this far (share of the width) from its neighbours' median: dropped
    contact_label_frames: Annotated[str, one_of(CONTACT_LABEL_FRAMES)] = "before_contact"  # frames t that get a contact label: t < j, or all
    sample_frames: Annotated[str, one_of(SAMPLE_FRAMES)] = "labelled"  # rows for frames with at least one label, or every frame
    frame_stride: Annotated[int, at_least(1)] = 1  # take every n-th frame of a clip as a sample
    rows_per_shard: Annotated[int, at_least(1)] = 50_000
    workers: Annotated[int, at_least(1)] = 2
    seed: Annotated[int, at_least(0)] = 0  # GMM initialisation
    homography: HomographyConfig = field(default_factory=HomographyConfig)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)

    #: The params.yaml keys this stage reads (dvc.yaml lists exactly these).
    PARAMS: ClassVar[tuple[str, ...]] = ("extract", "future_offset")

    def __post_init__(self) -> None:  # the fields check themselves; here what relates two of them
        if self.min_contact_points < self.contact_modes:
            raise ValueError("min_contact_points must be >= contact_modes")
        if self.smoothing_window % 2 == 0 or self.smoothing_window <= self.smoothing_polyorder:
            raise ValueError("smoothing_window must be odd and > smoothing_polyorder")

    @classmethod
    def from_params(cls, params: Params) -> ExtractConfig:
        return from_mapping(cls, params.part("extract", "future_offset"), "extract")
