"""Benchmark of label extraction: frames/s, and the share of time in SIFT features + matching +
homographies versus the rest (contact points, GMM fits, projections).

    .venv/bin/python benchmarks/bench_extract.py [--clips 8] [--frames 64] [--size 128] [--workers 1 2]

Ingests synthetic clips and detects them with the classical detector into a temporary folder,
then times `extract` per worker count.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2

from hrp_pipeline.data import load_clips
from hrp_pipeline.detect.classical import ClassicalConfig, ClassicalDetector
from hrp_pipeline.data import read_detections
from hrp_pipeline.detect.pipeline import run_detect
from hrp_pipeline.extract.config import ExtractConfig
from hrp_pipeline.extract.labels import clip_labels
from hrp_pipeline.extract.pipeline import run_extract
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.ingest.pipeline import run_ingest
from hrp_pipeline.worlds.synthetic import SyntheticConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=8)
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--size", type=int, default=128, help="frame side (px); the paper preset stores 224")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        size = (args.size, args.size)
        synthetic = SyntheticConfig(n_clips=args.clips, frames_per_clip=args.frames, frame_size=size, style="procedural")
        n_frames = run_ingest(IngestConfig(frame_size=size, synthetic=synthetic), root / "clips").n_frames
        run_detect(ClassicalDetector(ClassicalConfig()), root / "clips", root / "dets", root / "cache", workers=2)
        print(f"{args.clips} synthetic clips, {n_frames} frames of {synthetic.frame_size[0]}x{synthetic.frame_size[1]}")

        # Where the time goes, one process, one OpenCV thread (as in a worker).
        cv2.setNumThreads(1)
        store, detections, config = load_clips(root / "clips"), read_detections(root / "dets"), ExtractConfig()
        homography = total = 0.0
        for clip_id in store.clip_ids:
            result = clip_labels(clip_id, store.frames(clip_id), detections[detections.clip_id == clip_id], config)
            homography += result.seconds["homography"]
            total += result.seconds["total"]
        print(f"per clip, 1 thread: {n_frames / total:.1f} frames/s; SIFT features + matching + homographies "
              f"{homography / total:.0%} of the time, the rest (contact points, GMM fits, projections) "
              f"{1 - homography / total:.0%}")

        for workers in args.workers:
            config = ExtractConfig(workers=workers)
            start = time.perf_counter()
            run_extract(config, root / "clips", root / "dets", root / "labels", root / "m.json", root / "qa.json")
            seconds = time.perf_counter() - start
            print(f"extract stage, {workers} worker(s): {n_frames / seconds:.1f} frames/s ({seconds:.1f} s)")


if __name__ == "__main__":
    main()
