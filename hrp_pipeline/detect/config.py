"""Typed params of the ``detect`` stage and the detector registry."""

from __future__ import annotations

from dataclasses import field
from pathlib import Path
from typing import Annotated, ClassVar

from hrp_pipeline.config import ConfigError, Params, at_least, from_mapping, one_of, section, within
from hrp_pipeline.data import ClipStore
from hrp_pipeline.detect import doh_arrays, epic_hoa
from hrp_pipeline.detect.base import ClipInfo, Detector, file_fingerprint
from hrp_pipeline.detect.classical import ClassicalConfig, ClassicalDetector
from hrp_pipeline.detect.doh import DetectionInputError
from hrp_pipeline.detect.doh_arrays import DohArraysConfig
from hrp_pipeline.detect.doh_detector import DohConfig, DohDetector
from hrp_pipeline.detect.truth import TruthConfig, TruthDetector
from hrp_pipeline.detect.epic_hoa import EpicHoaConfig
from hrp_pipeline.detect.types import ClipDetections


class DohArraysDetector(Detector):
    """Imports the public 100DOH detector's per-frame arrays (see docs/detections.md)."""

    name = "doh_arrays"

    def __init__(self, config: DohArraysConfig, folder: Path) -> None:
        super().__init__(config)
        self.folder = folder

    def cache_config(self) -> dict:
        return {"hand_threshold": self.config.hand_threshold, "object_threshold": self.config.object_threshold}

    def input_fingerprint(self, clip: ClipInfo) -> dict:
        return file_fingerprint(doh_arrays.clip_files(self.folder, clip.clip_id))

    def check_inputs(self, clips: list[ClipInfo]) -> list[str]:
        if not self.folder.is_dir():
            raise DetectionInputError(f"detect.doh_arrays.path {self.folder} is not a folder (of <clip_id>.npz files)")
        without = [c.clip_id for c in clips if not doh_arrays.detection_file(self.folder, c.clip_id).is_file()]
        if clips and len(without) == len(clips):
            example = doh_arrays.detection_file(self.folder, clips[0].clip_id)
            raise DetectionInputError(f"no ingested clip has a detection file in {self.folder} (clip {clips[0].clip_id} "
                                      f"would be {example}): wrong folder, or detections of other clips?")
        warnings = [f"{len(without)} of {len(clips)} clips have no detection file in {self.folder} (no detections "
                    f"for them), e.g. {without[0]}"] if without else []
        orphans = doh_arrays.orphan_files(self.folder, [c.clip_id for c in clips])
        if orphans:
            names = ", ".join(str(p.relative_to(self.folder)) for p in orphans[:5])
            warnings.append(f"{len(orphans)} detection file(s) in {self.folder} match no ingested clip (ignored): {names}")
        return warnings

    def detect(self, clip: ClipInfo, store: ClipStore) -> ClipDetections:
        return doh_arrays.import_clip(self.folder, clip.clip_id, clip.n_frames, clip.frame_hw, self.config)


class EpicHoaDetector(Detector):
    """Imports EPIC-KITCHENS-100 hand-object detections, one pickle per video."""

    name = "epic_hoa"

    def __init__(self, config: EpicHoaConfig, folder: Path) -> None:
        super().__init__(config)
        self.folder = folder

    @staticmethod
    def video_id(clip: ClipInfo) -> str:
        if clip.video_path is None:
            raise DetectionInputError(
                f"clip {clip.clip_id} has no video: epic_hoa needs clips ingested from EPIC-KITCHENS videos")
        return Path(clip.video_path).stem

    def cache_config(self) -> dict:
        return {k: getattr(self.config, k) for k in ("video_fps", "hand_threshold", "object_threshold")}

    def input_fingerprint(self, clip: ClipInfo) -> dict:
        return file_fingerprint(epic_hoa.clip_files(self.folder, self.video_id(clip)))

    def detect(self, clip: ClipInfo, store: ClipStore) -> ClipDetections:
        return epic_hoa.import_clip(self.folder, self.video_id(clip), clip.start_sec, clip.fps, clip.n_frames,
                                    clip.frame_hw, self.config, clip_id=clip.clip_id)


DETECTORS = ("classical", "doh", "doh_arrays", "epic_hoa", "truth")


@section
class DetectConfig:
    detector: Annotated[str, one_of(DETECTORS)] = "classical"
    workers: Annotated[int, at_least(1)] = 2  # worker processes
    cache_dir: str = ".cache/detect"  # persistent per-clip cache (outside DVC outputs)
    max_hand_box_share: Annotated[float, within(0, 1)] = 0.5  # any detector: a hand box over this share of the frame is dropped
    max_implausible_share: Annotated[float, within(0, 1)] = 0.2  # more frames with implausible detections: the run warns
    classical: ClassicalConfig = field(default_factory=ClassicalConfig)
    doh: DohConfig = field(default_factory=DohConfig)
    doh_arrays: DohArraysConfig = field(default_factory=DohArraysConfig)
    epic_hoa: EpicHoaConfig = field(default_factory=EpicHoaConfig)

    PARAMS: ClassVar[tuple[str, ...]] = ("detect",)

    def __post_init__(self) -> None:
        for name in ("doh_arrays", "epic_hoa"):
            if self.detector == name and not getattr(self, name).path:
                raise ValueError(f"detector {name!r} needs detect.{name}.path")

    @classmethod
    def from_params(cls, params: Params) -> DetectConfig:
        return from_mapping(cls, params.part("detect"), "detect")

    def build(self, base_dir: Path = Path(".")) -> Detector:
        """The configured detector; relative paths are taken from ``base_dir``."""
        if self.detector == "classical":
            return ClassicalDetector(self.classical)
        if self.detector == "truth":
            return TruthDetector(TruthConfig())
        if self.detector == "doh":
            return DohDetector(self.doh, Path(base_dir))
        section = getattr(self, self.detector)
        folder = Path(section.path)
        folder = folder if folder.is_absolute() else Path(base_dir) / folder
        if not folder.is_dir():
            raise FileNotFoundError(f"detect.{self.detector}.path: {folder} is not a directory")
        return {"doh_arrays": DohArraysDetector, "epic_hoa": EpicHoaDetector}[self.detector](section, folder)

    def cache_path(self, base_dir: Path = Path(".")) -> Path:
        path = Path(self.cache_dir)
        path = path if path.is_absolute() else Path(base_dir) / path
        if path.exists() and not path.is_dir():
            raise ConfigError(f"detect.cache_dir {path} is a file, not a folder: remove it or set another cache_dir")
        return path
