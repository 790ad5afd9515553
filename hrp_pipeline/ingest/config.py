"""Typed params of the ``ingest`` stage (the ``ingest`` section and ``future_offset``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from hrp_pipeline.config import ConfigError, from_mapping
from hrp_pipeline.ingest.synthetic import SyntheticConfig

SOURCES = ("synthetic", "video_dir", "ego4d")


@dataclass(frozen=True)
class VideoDirConfig:
    path: str = ""  # folder of videos, relative to the repo root or absolute
    clips_csv: str = ""  # optional CSV of (video, start_sec, end_sec[, clip_id]); "" = one clip per video


@dataclass(frozen=True)
class Ego4DConfig:
    root: str = ""  # the Ego4D download folder (the one holding v2/)
    annotations: str = ""  # fho_main.json; "" = <root>/v2/annotations/fho_main.json
    video_subdir: str = "v2/full_scale"  # where <video_uid>.mp4 files lie, under root


@dataclass(frozen=True)
class IngestConfig:
    source: str = "synthetic"
    fps: float = 10.0  # frames kept per second of video
    frame_size: tuple[int, int] = (128, 128)  # (height, width) of stored frames
    workers: int = 2  # decoding processes for the video sources (the output does not depend on it)
    future_offset: int = 30  # the label horizon k: clips with at most k frames are dropped
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)
    video_dir: VideoDirConfig = field(default_factory=VideoDirConfig)
    ego4d: Ego4DConfig = field(default_factory=Ego4DConfig)

    #: The params.yaml keys this stage reads (dvc.yaml lists exactly these).
    PARAMS: ClassVar[tuple[str, ...]] = ("ingest", "future_offset")

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {', '.join(SOURCES)}, got {self.source!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if not self.fps > 0:
            raise ValueError(f"fps must be positive, got {self.fps}")
        if min(self.frame_size) < 16:
            raise ValueError(f"frame_size sides must be at least 16 px, got {self.frame_size}")
        if self.future_offset < 1:
            raise ValueError(f"future_offset must be at least 1, got {self.future_offset}")
        if self.synthetic.frame_size != self.frame_size:
            raise ValueError("synthetic.frame_size is derived from ingest.frame_size; do not set it")
        if self.source == "video_dir" and not self.video_dir.path:
            raise ValueError("source 'video_dir' needs ingest.video_dir.path")
        if self.source == "ego4d" and not self.ego4d.root:
            raise ValueError("source 'ego4d' needs ingest.ego4d.root")

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> IngestConfig:
        section = dict(params.get("ingest") or {})
        synthetic = dict(section.get("synthetic") or {})
        if "future_offset" in section:
            raise ConfigError("ingest.future_offset: future_offset is a top-level key (extract reads it too)")
        if "frame_size" in synthetic:
            raise ConfigError("ingest.synthetic.frame_size: set ingest.frame_size instead")
        frame_size = section.get("frame_size", list(cls.frame_size))
        section["synthetic"] = {**synthetic, "frame_size": frame_size}
        if "future_offset" in params:
            section["future_offset"] = params["future_offset"]
        return from_mapping(cls, section, "ingest")
