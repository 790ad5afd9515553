"""Typed params of the ``detect`` stage and the detector registry."""

from __future__ import annotations

from dataclasses import field
from pathlib import Path
from typing import Annotated, ClassVar

from hrp_pipeline.config import ConfigError, Params, at_least, from_mapping, one_of, section, within
from hrp_pipeline.detect.base import Detector
from hrp_pipeline.detect.classical import ClassicalConfig, ClassicalDetector
from hrp_pipeline.detect.doh_arrays import DohArraysConfig, DohArraysDetector
from hrp_pipeline.detect.doh_detector import DohConfig, DohDetector
from hrp_pipeline.detect.epic_hoa import EpicHoaConfig, EpicHoaDetector
from hrp_pipeline.detect.truth import TruthConfig, TruthDetector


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
