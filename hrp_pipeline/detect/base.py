"""The detector interface, the clip description detectors receive, and rows <-> detections."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pandas as pd

from hrp_pipeline.data import ClipStore
from hrp_pipeline.hashing import code_fingerprint, file_sha256
from hrp_pipeline.detect.types import ClipDetections, HandDetection


@dataclass(frozen=True)
class ClipInfo:
    """What a detector may know about a clip: its manifest row."""

    clip_id: str
    content_hash: str
    n_frames: int
    frame_hw: tuple[int, int]
    video_path: str | None
    start_sec: float
    fps: float
    source: str = ""  # the manifest's source: synthetic | sim_play | video_dir | ego4d

    @classmethod
    def from_row(cls, row: pd.Series) -> ClipInfo:
        return cls(
            clip_id=str(row.clip_id),
            content_hash=str(row.content_hash),
            n_frames=int(row.n_frames),
            frame_hw=(int(row.height), int(row.width)),
            video_path=None if pd.isna(row.video_path) else str(row.video_path),
            start_sec=float(row.start_sec),
            fps=float(row.fps),
            source=str(getattr(row, "source", "")),
        )


class Detector(ABC):
    """A per-clip hand-object detector or importer. Its cached results are keyed by
    :attr:`code_version`, measured from the source, so no edit needs a version bumped by hand."""

    name: ClassVar[str]
    #: The libraries whose versions can change this detector's output (they enter
    #: :attr:`code_version`; tests/detect/test_stage.py checks them against its imports).
    libraries: ClassVar[tuple[str, ...]] = ("numpy",)

    def __init__(self, config: Any) -> None:
        self.config = config

    @property
    def code_version(self) -> str:
        """The detector's code: the source of its class's module and of every project file that
        module imports, helpers included, with the versions of :attr:`libraries`
        (:func:`hrp_pipeline.hashing.code_fingerprint`): an edit or an upgrade that may change its
        output is a new key, an edit to another detector or stage is not."""
        return code_fingerprint(type(self).__module__, self.libraries)

    def cache_config(self) -> dict:
        """The params that change this detector's output (they enter the cache key)."""
        return asdict(self.config)

    def input_fingerprint(self, clip: ClipInfo) -> dict:
        """Identity of the input files read for ``clip`` besides its frames (importers)."""
        return {}

    def check_inputs(self, clips: list[ClipInfo]) -> list[str]:
        """Whole-run checks before detecting; returns warnings to print (e.g. orphan files)."""
        return []

    @abstractmethod
    def detect(self, clip: ClipInfo, store: ClipStore) -> ClipDetections:
        """Detections for every frame of one clip."""


def file_fingerprint(paths: list[Path]) -> dict:
    """sha256 of each input file, by file name: the cache follows content, not timestamps."""
    return {Path(path).name: file_sha256(path) for path in paths}


def to_columns(detections: ClipDetections) -> dict[str, list]:
    """Table columns (contract ``DETECTIONS_SCHEMA``) for one clip, ordered by frame then side."""
    hands = sorted(detections.hands, key=lambda h: (h.frame_index, h.side, h.box))
    columns: dict[str, list] = {name: [] for name in (
        "clip_id", "frame_index", "hand_side", "hand_box", "hand_score", "contact_state", "has_object",
        "object_box", "object_score", "wrist_xy", "wrist_from_detector")}
    for h in hands:
        x1, y1, x2, y2 = h.box
        wrist = h.wrist_xy if h.wrist_xy is not None else ((x1 + x2) / 2, (y1 + y2) / 2)
        columns["clip_id"].append(detections.clip_id)
        columns["frame_index"].append(h.frame_index)
        columns["hand_side"].append(h.side)
        columns["hand_box"].append(list(h.box))
        columns["hand_score"].append(h.score)
        columns["contact_state"].append(h.contact_state)
        columns["has_object"].append(h.object_box is not None)
        columns["object_box"].append(list(h.object_box) if h.object_box is not None else [0.0] * 4)
        columns["object_score"].append(h.object_score if h.object_box is not None else 0.0)
        columns["wrist_xy"].append(list(wrist))
        columns["wrist_from_detector"].append(h.wrist_xy is not None)
    return columns


def from_frame(df: pd.DataFrame, clip_id: str) -> ClipDetections:
    """The inverse of :func:`to_columns` for one clip's rows (a DataFrame of the table)."""
    hands = [
        HandDetection(
            frame_index=int(r.frame_index),
            side=int(r.hand_side),
            box=tuple(float(v) for v in r.hand_box),
            score=float(r.hand_score),
            contact_state=int(r.contact_state),
            object_box=tuple(float(v) for v in r.object_box) if r.has_object else None,
            object_score=float(r.object_score),
            wrist_xy=tuple(float(v) for v in r.wrist_xy) if r.wrist_from_detector else None,
        )
        for r in df.itertuples()
    ]
    return ClipDetections(clip_id, hands)


def box_array(boxes) -> np.ndarray:
    """(N, 4) float array from a column of boxes (possibly empty)."""
    return np.asarray([list(b) for b in boxes], dtype=np.float64).reshape(-1, 4)
