"""Benchmark of the detect stage: classical frames/s per worker count, and the cached re-run.

    .venv/bin/python benchmarks/bench_detect.py [--clips 16] [--frames 64] [--workers 1 2]

Ingests synthetic clips into a temporary folder, detects them with an empty cache for each
worker count, then re-runs with the warm cache. Prints frames/s and the cached re-run's time as
a ratio to the first (uncached) run.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from hrp_pipeline.detect.classical import ClassicalConfig, ClassicalDetector
from hrp_pipeline.detect.pipeline import run_detect
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.ingest.pipeline import run_ingest
from hrp_pipeline.worlds.synthetic import SyntheticConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=16)
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        synthetic = SyntheticConfig(n_clips=args.clips, frames_per_clip=args.frames, style="procedural")
        summary = run_ingest(IngestConfig(synthetic=synthetic), root / "clips")
        n_frames = summary.n_frames
        detector = ClassicalDetector(ClassicalConfig())
        print(f"{args.clips} synthetic clips, {n_frames} frames of {synthetic.frame_size[0]}x{synthetic.frame_size[1]}")
        first = None
        for workers in args.workers:
            cache = root / f"cache-{workers}"
            start = time.perf_counter()
            run_detect(detector, root / "clips", root / "dets", cache, workers=workers)
            seconds = time.perf_counter() - start
            first = first or (seconds, cache)
            print(f"classical, {workers} worker(s): {n_frames / seconds:7.1f} frames/s ({seconds:.2f} s, uncached)")
        start = time.perf_counter()
        run_detect(detector, root / "clips", root / "dets", first[1], workers=args.workers[0])
        cached = time.perf_counter() - start
        print(f"fully cached re-run: {cached:.2f} s = {cached / first[0]:.3f} x the first run "
              f"({first[0] / cached:.1f}x faster)")


if __name__ == "__main__":
    main()
