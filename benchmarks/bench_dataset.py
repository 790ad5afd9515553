"""Benchmark of the pre-training data loader: items/s per process at 224 px, and with DataLoader workers.

    .venv/bin/python benchmarks/bench_dataset.py [--clips 8] [--size 224] [--image-size 224]
                                                 [--batch 64] [--items 1024] [--workers 1 2]
                                                 [--codec lossless jpeg] [--quality 95]

Ingests synthetic clips of the realistic world at ``--size`` px into a temporary folder, once per
frame codec, and writes four label rows per frame (the labels' values do not matter to the
loader: they are in-memory tensors; the frames are what it reads). Then, for random indices as
pre-training draws them:

- one item at a time (``dataset[i]``, as the loader read before batched reads), whole batches
  (``dataset.batch``), whole batches of uint8 items (``image_dtype="uint8"``, converted on
  the GPU), all three read through Zarr as from a store over ``IN_MEMORY_BYTES``, and whole
  batches from the store read into memory (as a store within it is), in this process, with torch
  on one thread as in a worker; the four take turns over 5 rounds and the medians are printed;
- ``dataset.loader(batch, num_workers=N)`` for each N and item dtype, as items/s in all and per
  worker process (the batches cross from the workers to this process through shared memory).

Prints items/s, and the batched rates as ratios of the per-item one (the machine is shared).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from hrp_pipeline import contract, zarr_stores

from hrp_pipeline.pretrain import dataset as dataset_module
from hrp_pipeline.pretrain.dataset import IMAGE_DTYPES, AffordanceDataset
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.ingest.pipeline import run_ingest
from hrp_pipeline.worlds.synthetic import SyntheticConfig


def write_clips_and_labels(root: Path, n_clips: int, size: int, codec: str, quality: int) -> int:
    frame_size = (size, size)
    synthetic = SyntheticConfig(n_clips=n_clips, frames_per_clip=64, frame_size=frame_size)
    config = IngestConfig(frame_size=frame_size, synthetic=synthetic, frame_codec=codec, frame_quality=quality)
    run_ingest(config, root / "clips")
    manifest = contract.read_table(contract.ClipsLayout(root / "clips").manifest, "manifest").to_pandas()
    clip_ids = np.tile(np.repeat(manifest.clip_id.to_numpy(), manifest.n_frames.to_numpy()), ROWS_PER_FRAME)
    frame_index = np.tile(np.concatenate([np.arange(n) for n in manifest.n_frames]), ROWS_PER_FRAME)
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


#: Label rows per frame: an epoch long enough to time the loader past its prefetched batches.
ROWS_PER_FRAME = 4


def rate(n_items: int, seconds: float) -> float:
    return n_items / seconds


def bench_one_process(datasets: dict[str, AffordanceDataset], indices: np.ndarray, batch: int,
                      rounds: int = 5) -> dict[str, float]:
    """Median items/s over ``rounds`` of each way of reading, the ways taking turns (the machine is shared)."""
    float_items = datasets["float32"]
    ways = {
        "one at a time": lambda part: [float_items[int(i)] for i in part],
        "in batches": lambda part: [float_items.batch(part[s : s + batch]) for s in range(0, len(part), batch)],
        "in batches, uint8": lambda part: [datasets["uint8"].batch(part[s : s + batch])
                                           for s in range(0, len(part), batch)],
        "in batches, from memory": lambda part: [datasets["memory"].batch(part[s : s + batch])
                                                 for s in range(0, len(part), batch)],
    }
    for dataset in datasets.values():
        dataset[0]  # open the store
    rates: dict[str, list[float]] = {name: [] for name in ways}
    per_round = len(indices) // rounds
    for r in range(rounds):
        part = indices[r * per_round : (r + 1) * per_round]
        for name, read in ways.items():
            start = time.perf_counter()
            read(part)
            rates[name].append(rate(len(part), time.perf_counter() - start))
    return {name: float(np.median(values)) for name, values in rates.items()}


def bench_loader(dataset: AffordanceDataset, n_items: int, batch: int, workers: int) -> float:
    loader = dataset.loader(batch, num_workers=workers, drop_last=True, generator=torch.Generator().manual_seed(0))
    batches = iter(loader)
    for _ in range(2 * workers + 1):  # start the workers and drain what they prefetched before the clock
        next(batches)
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
    parser.add_argument("--items", type=int, default=1280)
    parser.add_argument("--workers", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--codec", nargs="+", default=["lossless", "jpeg"], choices=zarr_stores.FRAME_CODECS)
    parser.add_argument("--quality", type=int, default=95)
    args = parser.parse_args()
    torch.set_num_threads(1)  # as in a DataLoader worker
    # Every dataset reads through Zarr, as from a store over the limit, but the one "from memory".
    dataset_module.IN_MEMORY_BYTES = 0
    for codec in args.codec:
        with tempfile.TemporaryDirectory(prefix="h15b-bench-dataset-") as tmp:
            root = Path(tmp)
            n = write_clips_and_labels(root, args.clips, args.size, codec, args.quality)
            indices = np.random.default_rng(1).integers(0, n, args.items)
            name = codec if codec == "lossless" else f"{codec} q{args.quality}"
            print(f"{name}: {n // ROWS_PER_FRAME} frames of {args.size} px, items of {args.image_size} px, batches of {args.batch}")
            datasets = {dtype: AffordanceDataset(root / "labels", root / "clips", args.image_size, dtype)
                        for dtype in IMAGE_DTYPES}
            dataset_module.IN_MEMORY_BYTES = 1 << 62
            datasets["memory"] = AffordanceDataset(root / "labels", root / "clips", args.image_size)
            datasets["memory"][0]  # read into memory now, under this limit
            dataset_module.IN_MEMORY_BYTES = 0
            rates = bench_one_process(datasets, indices, args.batch)
            single, batched = rates["one at a time"], rates["in batches"]
            print(f"  one process, float32 items: {single:.0f} items/s one at a time, {batched:.0f} items/s in "
                  f"batches ({batched / single:.2f}x); uint8 items in batches: {rates['in batches, uint8']:.0f} "
                  f"items/s ({rates['in batches, uint8'] / single:.2f}x); float32 items in batches from memory: "
                  f"{rates['in batches, from memory']:.0f} items/s ({rates['in batches, from memory'] / batched:.2f}x "
                  "the batches through Zarr)")
            for workers in args.workers:
                for dtype in IMAGE_DTYPES:
                    dataset = AffordanceDataset(root / "labels", root / "clips", args.image_size, dtype)
                    total = bench_loader(dataset, args.items, args.batch, workers)
                    print(f"  loader, {workers} worker(s), {dtype} items: {total:.0f} items/s, "
                          f"{total / workers:.0f} per worker ({total / batched:.2f}x the one-process float32 "
                          "batched rate)")


if __name__ == "__main__":
    main()
