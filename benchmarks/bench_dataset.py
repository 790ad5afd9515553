"""Benchmark of the pre-training data loader: items/s per process at 224 px, and with DataLoader workers.

    .venv/bin/python benchmarks/bench_dataset.py [--clips 8] [--size 224] [--image-size 224]
                                                 [--batch 64] [--items 1024] [--workers 1 2]
                                                 [--codec lossless jpeg] [--quality 95]

Ingests synthetic clips of the realistic world at ``--size`` px into a temporary folder, once per
frame codec, and writes one label row per frame (the labels' values do not matter to the loader:
they are in-memory tensors; the frames are what it reads). Then, for random indices as
pre-training draws them:

- one item at a time (``dataset[i]``, what the loader did before batched reads) and whole
  batches (``dataset.batch``), in this process, with torch on one thread as in a worker;
- ``dataset.loader(batch, num_workers=N)`` for each N, as items/s in all and per worker process.

Prints items/s, and the batched rate as a ratio of the per-item one (the machine is shared).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from hrp_pipeline import contract
from hrp_pipeline.extract.dataset import AffordanceDataset
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.ingest.pipeline import run_ingest
from hrp_pipeline.ingest.synthetic import SyntheticConfig


def write_clips_and_labels(root: Path, n_clips: int, size: int, codec: str, quality: int) -> int:
    frame_size = (size, size)
    synthetic = SyntheticConfig(n_clips=n_clips, frames_per_clip=64, frame_size=frame_size)
    config = IngestConfig(frame_size=frame_size, synthetic=synthetic, frame_codec=codec, frame_quality=quality)
    run_ingest(config, root / "clips")
    manifest = contract.read_table(contract.ClipsLayout(root / "clips").manifest, "manifest").to_pandas()
    clip_ids = np.repeat(manifest.clip_id.to_numpy(), manifest.n_frames.to_numpy())
    frame_index = np.concatenate([np.arange(n) for n in manifest.n_frames])
    n = len(clip_ids)
    rng = np.random.default_rng(0)
    (root / "labels").mkdir()
    contract.write_table(contract.LabelsLayout(root / "labels").shard(0), "labels", {
        "clip_id": clip_ids.tolist(), "frame_index": frame_index.astype(np.int32),
        "contact": rng.random((n, 10), dtype=np.float32).tolist(), "contact_mask": rng.random(n) < 0.3,
        "hand": rng.random((n, 2), dtype=np.float32).tolist(), "hand_mask": rng.random(n) < 0.6,
        "object": rng.random((n, 4), dtype=np.float32).tolist(), "object_mask": rng.random(n) < 0.5,
        **{f"{name}_inliers": np.full(n, 50, np.int32) for name in ("contact", "hand", "object")},
        "contact_frame": np.full(n, -1, np.int32), "hand_side": np.ones(n, np.int8),
    })
    return n


def rate(n_items: int, seconds: float) -> float:
    return n_items / seconds


def bench_one_process(dataset: AffordanceDataset, indices: np.ndarray, batch: int) -> tuple[float, float]:
    dataset[0]  # open the store
    n_single = min(len(indices), 384)
    start = time.perf_counter()
    for i in indices[:n_single]:
        dataset[int(i)]
    single = rate(n_single, time.perf_counter() - start)
    start = time.perf_counter()
    for s in range(0, len(indices), batch):
        dataset.batch(indices[s : s + batch])
    return single, rate(len(indices), time.perf_counter() - start)


def bench_loader(dataset: AffordanceDataset, n_items: int, batch: int, workers: int) -> float:
    loader = dataset.loader(batch, num_workers=workers, drop_last=True, generator=torch.Generator().manual_seed(0))
    batches = iter(loader)
    next(batches)  # start the workers (and fill their prefetch queues) before the clock
    start, seen = time.perf_counter(), 0
    for item in batches:
        seen += len(item["image"])
        if seen >= n_items:
            break
    return rate(seen, time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=8)
    parser.add_argument("--size", type=int, default=224, help="stored frame side (px); the paper preset stores 224")
    parser.add_argument("--image-size", type=int, default=224, help="item side (pretrain.image_size)")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--items", type=int, default=1024)
    parser.add_argument("--workers", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--codec", nargs="+", default=["lossless", "jpeg"], choices=contract.FRAME_CODECS)
    parser.add_argument("--quality", type=int, default=95)
    args = parser.parse_args()
    torch.set_num_threads(1)  # as in a DataLoader worker
    for codec in args.codec:
        with tempfile.TemporaryDirectory(prefix="h15b-bench-dataset-") as tmp:
            root = Path(tmp)
            n = write_clips_and_labels(root, args.clips, args.size, codec, args.quality)
            dataset = AffordanceDataset(root / "labels", root / "clips", image_size=args.image_size)
            indices = np.random.default_rng(1).integers(0, n, args.items)
            name = codec if codec == "lossless" else f"{codec} q{args.quality}"
            print(f"{name}: {n} frames of {args.size} px, items of {args.image_size} px, batches of {args.batch}")
            single, batched = bench_one_process(dataset, indices, args.batch)
            print(f"  one process: {single:.0f} items/s one at a time, {batched:.0f} items/s in batches "
                  f"({batched / single:.2f}x)")
            for workers in args.workers:
                total = bench_loader(dataset, args.items, args.batch, workers)
                print(f"  loader, {workers} worker(s): {total:.0f} items/s, {total / workers:.0f} per worker "
                      f"({total / batched:.2f}x the one-process batched rate)")


if __name__ == "__main__":
    main()
