"""Benchmark of the frame codecs (ingest.frame_codec): KB per stored frame, encode and decode speed.

    .venv/bin/python benchmarks/bench_frames.py [--clips 4] [--sizes 128 224] [--qualities 95 90 75]

Ingests synthetic clips of the realistic world (photo tables, every skin tone, an mp4v round trip)
losslessly at each size into a temporary folder, then writes the same frames into a store per
codec. For each it prints: KB per frame on disk (shard files and metadata), the PSNR against the
lossless frames, encode and decode speed of the codec alone on one thread (frames/s), and of
the store (writing every frame; reading every frame one at a time, as the data loader does).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr


from hrp_pipeline import zarr_stores
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.ingest.pipeline import run_ingest
from hrp_pipeline.worlds.synthetic import SyntheticConfig


def store_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def psnr(reference: np.ndarray, frames: np.ndarray) -> float:
    mse = np.mean((reference.astype(np.float64) - frames) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def codec_alone(codec: zarr_stores.FrameCodec, frames: np.ndarray) -> tuple[float, float]:
    """Frames/s of the chunk codec itself (encode, decode), one frame per call, this thread only."""
    if codec.name == "lossless":
        import numcodecs

        chunk = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.BITSHUFFLE)
        numcodecs.blosc.set_nthreads(1)
        payloads = [np.ascontiguousarray(frame) for frame in frames]
    else:
        import imagecodecs.numcodecs

        chunk = imagecodecs.numcodecs.Jpeg(level=codec.quality, subsampling="444")
        payloads = list(frames)
    encode = decode = 0.0
    for _ in range(3):  # the best of three: the machine is shared
        start = time.perf_counter()
        encoded = [chunk.encode(payload) for payload in payloads]
        encode = max(encode, len(frames) / (time.perf_counter() - start))
        start = time.perf_counter()
        for data in encoded:
            chunk.decode(data)
        decode = max(decode, len(frames) / (time.perf_counter() - start))
    return encode, decode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=4)
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 224])
    parser.add_argument("--qualities", type=int, nargs="+", default=[95, 90, 75])
    args = parser.parse_args()
    codecs = [zarr_stores.LOSSLESS, *(zarr_stores.FrameCodec("jpeg", q) for q in args.qualities)]
    with tempfile.TemporaryDirectory(prefix="h15b-bench-frames-") as tmp:
        root = Path(tmp)
        for size in args.sizes:
            frame_size = (size, size)
            synthetic = SyntheticConfig(n_clips=args.clips, frames_per_clip=64, frame_size=frame_size)
            run_ingest(IngestConfig(frame_size=frame_size, synthetic=synthetic), root / f"clips-{size}")
            reference = np.asarray(zarr.open_array(str(root / f"clips-{size}" / "frames.zarr"), mode="r")[:])
            n = len(reference)
            print(f"{n} frames of {size}x{size} (synthetic, realistic world)")
            lossless_kb = None
            for codec in codecs:
                path = root / f"{codec.name}-{codec.quality}-{size}.zarr"
                start = time.perf_counter()
                writer = zarr_stores.FrameStoreWriter(path, size, size, codec)
                writer.append(reference)
                writer.close()
                write = n / (time.perf_counter() - start)
                frames = zarr_stores.open_frames(path)
                start = time.perf_counter()
                back = np.stack([frames[i] for i in range(n)])
                read = n / (time.perf_counter() - start)
                kb = store_bytes(path) / n / 1024
                lossless_kb = lossless_kb or kb
                encode, decode = codec_alone(codec, reference)
                name = "lossless (Blosc zstd)" if codec.name == "lossless" else f"jpeg q{codec.quality} (4:4:4)"
                print(f"  {name:22s} {kb:6.1f} KB/frame ({lossless_kb / kb:4.1f}x smaller), PSNR {psnr(reference, back):5.1f} dB; "
                      f"codec alone: encode {encode:5.0f}/s, decode {decode:5.0f}/s; "
                      f"store: write {write:4.0f}/s, read one at a time {read:4.0f}/s")


if __name__ == "__main__":
    main()
