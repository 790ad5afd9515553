"""Benchmark of label extraction on the default clips: frames/s per worker, and the share of the
time that is SIFT itself (features + descriptors), matching and homographies, and the rest.

    .venv/bin/python benchmarks/bench_extract.py [--clips 16] [--frames 64] [--size 128] [--workers 1 2]
                                                 [--max-features 0 150] [--repeats 3]

Ingests the default synthetic clips (the realistic world, as params.yaml) and detects them with the
classical detector into a temporary folder, then, for each ``extract.homography.max_features``:

- what one worker does, in one thread (a worker computes with its share of the cores): read a
  clip's frames and label it, clip after clip; frames/s is the rate one worker keeps up, the
  fastest of ``--repeats`` passes (the one other work on a shared machine disturbed least);
- the `extract` stage per worker count, wall clock, and what of it is the fixed cost of starting
  the worker processes (imports: scipy, scikit-learn, pandas) and writing the output and QA.

Figures are machine-specific: state the CPU (``lscpu``) with them.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from hrp_pipeline import threads
from hrp_pipeline.data import load_clips, read_detections
from hrp_pipeline.detect.classical import ClassicalConfig, ClassicalDetector
from hrp_pipeline.detect.pipeline import run_detect
from hrp_pipeline.extract.config import ExtractConfig
from hrp_pipeline.extract.homography import HomographyConfig
from hrp_pipeline.extract.labels import clip_labels
from hrp_pipeline.extract.pipeline import run_extract
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.ingest.pipeline import run_ingest
from hrp_pipeline.worlds.synthetic import SyntheticConfig


def one_worker(root: Path, config: ExtractConfig) -> tuple[float, dict[str, float]]:
    """Frames/s of one worker's loop in one thread, and where its time goes (seconds)."""
    threads.apply(1)  # OpenCV, and the BLAS pool of the matcher's matrix product
    store, detections = load_clips(root / "clips"), read_detections(root / "dets")
    spent: dict[str, float] = defaultdict(float)
    n_frames = 0
    start = time.perf_counter()
    for clip_id in store.clip_ids:
        read = time.perf_counter()
        frames = store.frames(clip_id)
        spent["read frames"] += time.perf_counter() - read
        result = clip_labels(clip_id, frames, detections[detections.clip_id == clip_id], config)
        spent["SIFT features + descriptors"] += result.seconds["sift"]
        spent["matching + homographies"] += result.seconds["homography"] - result.seconds["sift"]
        spent["the rest (skin masks, contact points, GMM fits, projections)"] += (
            result.seconds["total"] - result.seconds["homography"])
        n_frames += len(frames)
    return n_frames / (time.perf_counter() - start), dict(spent)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=16)
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--size", type=int, default=128, help="frame side (px); the paper preset stores 224")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--max-features", type=int, nargs="+", default=[HomographyConfig().max_features, 150],
                        help="extract.homography.max_features to compare (0, the default: every SIFT keypoint)")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes of the one-worker loop")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        size = (args.size, args.size)
        synthetic = SyntheticConfig(n_clips=args.clips, frames_per_clip=args.frames, frame_size=size)
        n_frames = run_ingest(IngestConfig(frame_size=size, synthetic=synthetic), root / "clips").n_frames
        run_detect(ClassicalDetector(ClassicalConfig()), root / "clips", root / "dets", root / "cache", workers=2)
        print(f"{args.clips} synthetic clips ({synthetic.style}), {n_frames} frames of {size[0]}x{size[1]}")
        for max_features in args.max_features:
            config = ExtractConfig(homography=HomographyConfig(max_features=max_features))
            one_worker(root, config)  # warm: imports, first calls
            passes = sorted((one_worker(root, config) for _ in range(args.repeats)), key=lambda p: -p[0])
            rate, spent = passes[0]  # the fastest pass: the least disturbed by other work on the machine
            total = sum(spent.values())
            print(f"\nmax_features {max_features}: one worker (one thread) {rate:.0f} frames/s (fastest of "
                  f"{args.repeats} passes; slowest {passes[-1][0]:.0f}); of its time "
                  + ", ".join(f"{name} {seconds / total:.0%}" for name, seconds in spent.items()))
            for workers in args.workers:
                start = time.perf_counter()
                run_extract(ExtractConfig(workers=workers, homography=config.homography), root / "clips",
                            root / "dets", root / f"labels-{max_features}-{workers}", root / "m.json", root / "qa.json")
                seconds = time.perf_counter() - start
                fixed = seconds - n_frames / rate / workers
                print(f"  extract stage, {workers} worker(s): {n_frames / seconds:.0f} frames/s in all, "
                      f"{n_frames / seconds / workers:.0f} per worker ({seconds:.1f} s, of which about {fixed:.1f} s "
                      f"start-up, output and QA beyond the workers' share of the labelling)")


if __name__ == "__main__":
    main()
