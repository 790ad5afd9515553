"""``detect.detector: doh``: the public 100DOH hand-object model run inside the pipeline.

The network itself (ResNet-101 Faster R-CNN with the contact, offset and side heads, in plain
PyTorch) lives in :mod:`hrp_pipeline.detect.doh_net`. This module is the detector around it:
it reads a clip's frames from the clip store, runs them through the model in batches, and
turns the demo's per-frame ``hand_dets`` / ``obj_dets`` arrays into detections with exactly the
code the ``doh_arrays`` importer uses (:func:`~hrp_pipeline.detect.doh_arrays.clip_from_arrays`:
same validation, thresholds, hand-object matching and scaling). With ``save_arrays`` set, the
arrays are also written in the ``doh_arrays`` layout, so they can be shared and re-imported
with ``detector: doh_arrays`` (which gives the same detections).

The paper takes the wrist from FrankMocap, which is not available here: a hand's wrist is the
``<clip_id>.wrist.npz`` keypoint when ``wrists`` names a folder holding one, and the hand-box
centre otherwise (docs/detections.md).

The model is loaded lazily, once per worker process, and never pickled to the workers.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import numpy as np
from tqdm import tqdm

from hrp_pipeline.config import NOT_EMPTY, SHARE, at_least, one_of, section
from hrp_pipeline.data import ClipStore
from hrp_pipeline.detect import doh_arrays
from hrp_pipeline.detect.base import ClipInfo, Detector, file_fingerprint
from hrp_pipeline.detect.doh_arrays import DohArraysConfig
from hrp_pipeline.detect.types import ClipDetections

#: Where `make` and the docs put the public checkpoint (the file name is the public one).
DEFAULT_CHECKPOINT = "models/doh/faster_rcnn_1_8_132028.pth"
DEVICES = ("auto", "cpu", "cuda")
AUTOCAST = ("none", "bf16", "fp16")


@section
class DohConfig:
    checkpoint: Annotated[str, NOT_EMPTY] = DEFAULT_CHECKPOINT  # the public faster_rcnn_1_8_132028.pth (relative to the repo root)
    device: Annotated[str, one_of(DEVICES)] = "auto"  # auto (cuda when available) | cpu | cuda
    batch_size: Annotated[int, at_least(1)] = 4  # frames per forward pass
    autocast: Annotated[str, one_of(AUTOCAST)] = "none"  # none | bf16 | fp16 (GPU only): half-precision inference
    hand_threshold: Annotated[float, SHARE] = 0.5  # hands kept when score >= this (the demo's thresh_hand)
    object_threshold: Annotated[float, SHARE] = 0.5  # objects kept when score >= this (the demo's thresh_obj)
    scale: Annotated[int, at_least(1)] = 600  # shorter image side the model sees (the demo's TEST.SCALES)
    max_size: Annotated[int, at_least(1)] = 1000  # longer side at most (the demo's TEST.MAX_SIZE)
    rois: Annotated[int, at_least(1)] = 300  # proposals per frame after the RPN's NMS (the demo's TEST.RPN_POST_NMS_TOP_N)
    save_arrays: str = ""  # folder: also write <clip_id>.npz in the doh_arrays layout ("" = no)
    wrists: str = ""  # folder of <clip_id>.wrist.npz hand keypoints ("" = hand-box centres)

    def thresholds(self) -> DohArraysConfig:
        """The importer's config with these thresholds (one conversion path, see module doc)."""
        return DohArraysConfig(hand_threshold=self.hand_threshold, object_threshold=self.object_threshold)


def _folder(value: str, base_dir: Path) -> Path | None:
    if not value:
        return None
    path = Path(value)
    return path if path.is_absolute() else Path(base_dir) / path


class DohDetector(Detector):
    """Runs the public 100DOH model on every frame (see the module docstring)."""

    name = "doh"
    libraries = ("numpy", "opencv-python-headless", "torch")  # resizing, the network

    def __init__(self, config: DohConfig, base_dir: Path = Path(".")) -> None:
        super().__init__(config)
        path = Path(config.checkpoint)
        self.checkpoint = path if path.is_absolute() else Path(base_dir) / path
        self.save_dir = _folder(config.save_arrays, base_dir)
        self.wrist_dir = _folder(config.wrists, base_dir)
        from hrp_pipeline.detect.doh_net.checkpoint import checkpoint_sha256, where_to_get

        if not self.checkpoint.is_file():  # before any worker starts
            raise FileNotFoundError(where_to_get(self.checkpoint))
        self.checkpoint_sha256 = checkpoint_sha256(self.checkpoint)
        self._runner = None

    def __getstate__(self) -> dict:  # workers load the model themselves
        return {**self.__dict__, "_runner": None}

    def cache_config(self) -> dict:
        # The device and batch size do not change the detections beyond float rounding; the
        # precision does, measurably (benchmarks/bench_doh.py), so it enters the key.
        keep = ("autocast", "hand_threshold", "object_threshold", "scale", "max_size", "rois")
        return {**{k: getattr(self.config, k) for k in keep}, "checkpoint_sha256": self.checkpoint_sha256}

    def input_fingerprint(self, clip: ClipInfo) -> dict:
        if self.wrist_dir is None:
            return {}
        return file_fingerprint([p for p in [doh_arrays.wrist_file(self.wrist_dir, clip.clip_id)] if p.is_file()])

    def check_inputs(self, clips: list[ClipInfo]) -> list[str]:
        """The checkpoint's layout, in the main process before any frame: a wrong file is one
        error line here, not a traceback from every worker."""
        self.runner  # noqa: B018 - loads and checks the checkpoint (workers load their own copy)
        return []

    @property
    def runner(self):
        if self._runner is None:
            from hrp_pipeline.detect.doh_net import DohRunner, RunnerConfig, load_checkpoint

            config = self.config
            net = load_checkpoint(self.checkpoint, post_nms_top_n=config.rois)  # the runner moves it to its device
            self._runner = DohRunner(net, RunnerConfig(
                device=config.device, batch_size=config.batch_size, autocast=config.autocast,
                scale=config.scale, max_size=config.max_size,
                score_threshold=min(config.hand_threshold, config.object_threshold)))
        return self._runner

    def clip_arrays(self, clip: ClipInfo, store: ClipStore) -> dict[str, np.ndarray]:
        """The demo's arrays for every frame of ``clip``, in the ``doh_arrays`` npz layout."""
        per_frame: list[tuple[np.ndarray, np.ndarray]] = []
        step = self.config.batch_size * 4  # frames read from the store at a time
        for start in tqdm(range(0, clip.n_frames, step), desc=f"doh {clip.clip_id}", unit="batch",
                          total=math.ceil(clip.n_frames / step), leave=False, disable=clip.n_frames <= step):
            per_frame.extend(self.runner.detect(store.frames(clip.clip_id, start, start + step)))
        return doh_arrays.frame_arrays(per_frame, clip.frame_hw)

    def detect(self, clip: ClipInfo, store: ClipStore) -> ClipDetections:
        arrays = self.clip_arrays(clip, store)
        folder = self.save_dir or self.checkpoint.parent
        path = doh_arrays.detection_file(folder, clip.clip_id)
        if self.save_dir is not None:
            doh_arrays.write_npz(path, arrays)
        wrists = None if self.wrist_dir is None else doh_arrays.wrist_file(self.wrist_dir, clip.clip_id)
        return doh_arrays.clip_from_arrays(arrays, path, clip.clip_id, clip.n_frames, clip.frame_hw,
                                           self.config.thresholds(), wrists)

