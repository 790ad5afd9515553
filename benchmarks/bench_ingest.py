"""Benchmark of the ingest stage on real encoded video: decode rate, ms per clip-second, bytes per frame.

    .venv/bin/python benchmarks/bench_ingest.py [--videos 2] [--seconds 10] [--size 1920 1080]
        [--src-fps 30] [--clip-seconds 5] [--fps 10] [--frame-size 224 224] [--workers 1 2] [--workdir DIR]

Writes ``--videos`` test videos with cv2.VideoWriter (mp4v: MPEG-4 Part 2; opencv-python-headless
ships no H.264 encoder, so Ego4D's H.264 is not what is decoded here) at ``--size`` and
``--src-fps`` (defaults 1920x1080 at 30 fps, like Ego4D's full_scale videos): a panning noise
texture, moving shapes, per-frame sensor noise, and a binary strip coding each frame's index.
Then runs ``run_ingest``, the function ``hrp-pipeline ingest`` calls (once per ``--workers``
value: decoding processes, each single-threaded as in the stage), with source ``video_dir``
and a clips CSV cutting each video into ``--clip-seconds`` clips (0: one clip per video), at
ingest ``--fps`` and ``--frame-size`` (height width). With one worker, OpenCV/FFmpeg threads are
left at their defaults, as in the stage.

Prints source frames decoded per second, stored frames per second, ms per clip-second, bytes
on disk per stored frame, peak memory during ingest, the encode time (not part of ingest), a
check that every stored frame is the source frame the sampling rule asks for (the index strip),
each clip's decode time (seeking cost), and the cost of 1K clips of 8 s extrapolated from it.
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from hrp_pipeline.config import Params
from hrp_pipeline.data import load_clips
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.ingest.pipeline import run_ingest
from hrp_pipeline.ingest.sources import list_video_dir
from hrp_pipeline.ingest.video import decode_interval, resize_frame

INDEX_BITS = 16  # the frame-index strip: up to 65535 frames per video


def _strip_geometry(width: int, height: int) -> tuple[int, int]:
    return width // (INDEX_BITS + 2), max(height // 12, 8)  # block width, strip height


class FrameMaker:
    """Textured, moving BGR frames, so the encoder (and later the decoder) does real work."""

    def __init__(self, width: int, height: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.width, self.height = width, height
        self.pad = max(width, height) // 8
        big = (height + 2 * self.pad, width + 2 * self.pad)
        coarse = rng.integers(0, 256, (big[0] // 16 + 1, big[1] // 16 + 1, 3), dtype=np.uint8)
        texture = cv2.resize(coarse, (big[1], big[0]), interpolation=cv2.INTER_CUBIC)
        fine = rng.integers(0, 48, (*big, 3), dtype=np.uint8)
        self.texture = cv2.add((texture.astype(np.uint16) * 4 // 5).astype(np.uint8), fine)
        self.noise = [rng.integers(0, 10, (height, width, 3), dtype=np.uint8) for _ in range(5)]
        self.shapes = [
            (rng.uniform(0, 1, 2), rng.uniform(-0.01, 0.01, 2), int(rng.integers(height // 20, height // 6)),
             tuple(int(c) for c in rng.integers(0, 256, 3)), bool(rng.integers(0, 2)))
            for _ in range(6)
        ]

    def __call__(self, index: int) -> np.ndarray:
        w, h, pad = self.width, self.height, self.pad
        dx = int(pad + pad * 0.9 * np.sin(index / 45.0))
        dy = int(pad + pad * 0.9 * np.cos(index / 60.0))
        frame = self.texture[dy : dy + h, dx : dx + w].copy()
        for (x0, y0), (vx, vy), radius, colour, round_ in self.shapes:
            x = int(((x0 + vx * index) % 1.0) * w)
            y = int(((y0 + vy * index) % 1.0) * h)
            if round_:
                cv2.circle(frame, (x, y), radius, colour, -1, cv2.LINE_AA)
            else:
                cv2.rectangle(frame, (x - radius, y - radius // 2), (x + radius, y + radius // 2), colour, -1)
        frame = cv2.add(frame, self.noise[index % len(self.noise)])
        block, strip = _strip_geometry(w, h)
        frame[:strip, : block * (INDEX_BITS + 2)] = 128
        for bit in range(INDEX_BITS):
            value = 255 if (index >> bit) & 1 else 0
            frame[:strip, (bit + 1) * block : (bit + 2) * block] = value
        return frame


def read_index(frame_rgb: np.ndarray, src_width: int, src_height: int) -> int:
    """The frame index coded in the strip, read from a stored (resized) frame."""
    height, width = frame_rgb.shape[:2]
    block, strip = _strip_geometry(src_width, src_height)
    y = int(strip / 2 * height / src_height)
    index = 0
    for bit in range(INDEX_BITS):
        x = int((bit + 1.5) * block * width / src_width)
        if frame_rgb[y, x].mean() > 128:
            index |= 1 << bit
    return index


def expected_indices(start_sec: float, end_sec: float, src_fps: float, fps: float, n_src: int) -> list[int]:
    """The source frames the documented sampling rule picks: per target time start + k/fps, the
    first frame whose timestamp (index / src_fps) reaches it, up to end_sec."""
    picked, target = [], start_sec
    for index in range(int(round(start_sec * src_fps)), n_src):
        t = index / src_fps
        if t >= end_sec - 1e-9:
            break
        if t + 1e-9 < target:
            continue
        picked.append(index)
        while target <= t + 1e-9:
            target += 1.0 / fps
    return picked


def disk_bytes(path: Path) -> tuple[int, int]:
    """(allocated bytes as du counts them, apparent bytes) under ``path``."""
    allocated = apparent = 0
    for folder, _, files in os.walk(path):
        for name in files:
            st = os.stat(Path(folder) / name)
            allocated += st.st_blocks * 512
            apparent += st.st_size
    return allocated, apparent


def _reset_peak_rss() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM (Linux)
        return True
    except OSError:
        return False


def _peak_rss_mib() -> float:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def write_videos(
    folder: Path, n: int, seconds: float, width: int, height: int, src_fps: float
) -> tuple[list[Path], float, float]:
    """The test videos, plus the seconds spent making frames and encoding them."""
    folder.mkdir(parents=True, exist_ok=True)
    paths, make_s, encode_s = [], 0.0, 0.0
    n_frames = int(round(seconds * src_fps))
    for v in range(n):
        path = folder / f"video_{v:02d}.mp4"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), src_fps, (width, height))
        if not writer.isOpened():
            raise SystemExit(f"cv2.VideoWriter cannot open {path} with mp4v")
        maker = FrameMaker(width, height, seed=v)
        for i in range(n_frames):
            t0 = time.perf_counter()
            frame = maker(i)
            t1 = time.perf_counter()
            writer.write(frame)
            encode_s += time.perf_counter() - t1
            make_s += t1 - t0
        t1 = time.perf_counter()
        writer.release()
        encode_s += time.perf_counter() - t1
        paths.append(path)
    return paths, make_s, encode_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--videos", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each test video")
    parser.add_argument("--size", type=int, nargs=2, default=[1920, 1080], metavar=("W", "H"), help="source video size")
    parser.add_argument("--src-fps", type=float, default=30.0, help="source video frame rate")
    parser.add_argument("--clip-seconds", type=float, default=5.0,
                        help="clip length in the CSV; 0 = one clip per video")
    parser.add_argument("--fps", type=float, default=10.0, help="ingest.fps")
    parser.add_argument("--frame-size", type=int, nargs=2, default=[224, 224], metavar=("H", "W"),
                        help="ingest.frame_size")
    parser.add_argument("--future-offset", type=int, default=30)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2],
                        help="ingest.workers values to time (decoding processes); the rest uses the last")
    parser.add_argument("--workdir", type=Path, default=None,
                        help="keep videos and output here (default: a temp folder)")
    args = parser.parse_args()
    width, height = args.size

    with tempfile.TemporaryDirectory() as tmp:
        root = args.workdir or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        print(f"{os.cpu_count()} CPUs; OpenCV {cv2.__version__}, cv2.getNumThreads() = {cv2.getNumThreads()} "
              "(left as the stage leaves it)")

        # 1. Test videos (not part of ingest).
        videos, make_s, encode_s = write_videos(root / "videos", args.videos, args.seconds, width, height, args.src_fps)
        n_src_total = int(round(args.seconds * args.src_fps)) * args.videos
        video_bytes = sum(p.stat().st_size for p in videos)
        mbps = video_bytes * 8 / (args.seconds * args.videos) / 1e6
        print(f"wrote {args.videos} videos of {args.seconds:g} s, {width}x{height} at {args.src_fps:g} fps, mp4v "
              f"(MPEG-4 Part 2; opencv-python-headless has no H.264 encoder, Ego4D is H.264): "
              f"{n_src_total} frames, {video_bytes / 1e6:.1f} MB, {mbps:.1f} Mbit/s")
        print(f"  making frames {make_s:.1f} s; encoding {encode_s:.1f} s = {n_src_total / encode_s:.1f} frames/s "
              "(not part of ingest)")

        # 2. The clips CSV.
        csv_path = ""
        if args.clip_seconds > 0:
            csv_path = root / "clips.csv"
            with csv_path.open("w", newline="") as f:
                out = csv.writer(f)
                out.writerow(["video", "start_sec", "end_sec"])
                for path in videos:
                    start = 0.0
                    while start + args.clip_seconds <= args.seconds + 1e-9:
                        out.writerow([path.name, f"{start:g}", f"{start + args.clip_seconds:g}"])
                        start += args.clip_seconds
        params = {
            "future_offset": args.future_offset,
            "ingest": {
                "source": "video_dir",
                "fps": args.fps,
                "frame_size": list(args.frame_size),
                "video_dir": {"path": str(root / "videos"), "clips_csv": str(csv_path)},
            },
        }
        specs, _ = list_video_dir(root / "videos", Path(csv_path) if csv_path else None)

        # 3. The stage's work, timed, per worker count (each a fresh output folder).
        wall = {}
        for workers in args.workers:
            params["ingest"]["workers"] = workers
            config = IngestConfig.from_params(Params.of(params))
            out_dir = root / f"clips-{workers}"
            reset = _reset_peak_rss()
            rss_before = _peak_rss_mib()
            start = time.perf_counter()
            summary = run_ingest(config, out_dir, base_dir=root)
            ingest_s = wall[workers] = time.perf_counter() - start
            peak = _peak_rss_mib()
            print(f"ingest.workers = {workers}: {ingest_s:.2f} s wall"
                  + (f" ({wall[args.workers[0]] / ingest_s:.2f}x the first)" if workers != args.workers[0] else ""))
        for line in summary.lines():
            print(line)

        store = load_clips(out_dir)
        manifest = store.manifest
        clip_seconds = float((manifest.end_sec - manifest.start_sec).sum())
        n_src = clip_seconds * args.src_fps  # source frames inside the clips' intervals
        n_stored = summary.n_frames
        allocated, apparent = disk_bytes(out_dir)
        raw = n_stored * args.frame_size[0] * args.frame_size[1] * 3
        print(f"ingest: {summary.n_clips} clips, {clip_seconds:g} s of video, {n_stored} frames of "
              f"{args.frame_size[0]}x{args.frame_size[1]} at {args.fps:g} fps, {ingest_s:.2f} s wall")
        print(f"  source frames decoded: {n_src / ingest_s:7.1f} /s ({n_src:.0f} frames in the clips' intervals; "
              "seeking decodes some more from the preceding keyframe)")
        print(f"  stored frames:         {n_stored / ingest_s:7.1f} /s")
        ms_per_clip_sec = ingest_s * 1000 / clip_seconds
        print(f"  per clip-second:       {ms_per_clip_sec:7.1f} ms ({clip_seconds / ingest_s:.2f}x real time)")
        print(f"  on disk: {allocated / n_stored:,.0f} bytes per stored frame "
              f"(du; apparent {apparent / n_stored:,.0f}; "
              f"raw {raw / n_stored:,.0f}, so {raw / apparent:.1f}x compression, lossless Blosc/zstd: depends on "
              f"content, this is synthetic texture + noise), {allocated / 1e6:.2f} MB in all")
        if reset:
            print(f"  peak RSS during ingest: {peak:.0f} MiB (process before: {rss_before:.0f} MiB)")
        else:
            print(f"  peak RSS of the process (cannot reset it here): {peak:.0f} MiB")

        # 4. Are the stored frames the right source frames (seeking at this resolution)?
        n_src_per_video = int(round(args.seconds * args.src_fps))
        bad = []
        for row in manifest.itertuples():
            frames = store.frames(row.clip_id)
            got = [read_index(f, width, height) for f in frames]
            want = expected_indices(row.start_sec, row.end_sec, args.src_fps, args.fps, n_src_per_video)
            if got != want:
                bad.append(f"{row.clip_id}: first stored {got[:3]} want {want[:3]} ({len(got)} vs {len(want)} frames)")
        print(f"frame-index check: {len(manifest) - len(bad)}/{len(manifest)} clips store exactly the source frames "
              "the sampling rule picks" + ("" if not bad else "; " + "; ".join(bad[:4])))

        # 5. Per clip, decode_interval alone (the stage's decoder; videos now in the page cache).
        times = []
        for spec in specs:
            t0 = time.perf_counter()
            decode_interval(spec.video_path, spec.start_sec, spec.end_sec, config.fps, config.frame_size)
            times.append((spec, time.perf_counter() - t0))
        decode_total = sum(t for _, t in times)
        print(f"decode_interval alone: {decode_total:.2f} s of the {ingest_s:.2f} s ({decode_total / ingest_s:.0%}); "
              "the rest is Zarr/Parquet writing, hashing and listing")
        for spec, t in times:
            length = (spec.end_sec if spec.end_sec is not None else args.seconds) - spec.start_sec
            print(f"  {spec.clip_id:28s} [{spec.start_sec:5.1f}, {spec.start_sec + length:5.1f}) s: "
                  f"{t * 1000 / length:6.1f} ms per clip-second")

        # 6. Where decode_interval's time goes: FFmpeg decoding vs colour conversion + resize.
        capture = cv2.VideoCapture(str(videos[0]))
        n_threads = capture.get(cv2.CAP_PROP_N_THREADS)
        t0, n_read = time.perf_counter(), 0
        frame = None
        while True:
            ok, got = capture.read()
            if not ok:
                break
            frame, n_read = got, n_read + 1
        read_s = (time.perf_counter() - t0) / n_read
        capture.release()
        t0 = time.perf_counter()
        for _ in range(20):
            resize_frame(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), config.frame_size)
        convert_s = (time.perf_counter() - t0) / 20
        print(f"  capture.read alone (sequential, FFmpeg decoder threads = {n_threads:g}): {read_s * 1000:.1f} ms per "
              f"{width}x{height} frame = {1 / read_s:.0f} frames/s; BGR->RGB + resize to "
              f"{args.frame_size[0]}x{args.frame_size[1]}: {convert_s * 1000:.1f} ms per stored frame")
        per_clip_second = args.src_fps * read_s + args.fps * convert_s
        print(f"  so a clip-second costs about {args.src_fps:g} x {read_s * 1000:.1f} + {args.fps:g} x "
              f"{convert_s * 1000:.1f} = {per_clip_second * 1000:.0f} ms before seeking and writing "
              f"({args.src_fps * read_s / per_clip_second:.0%} of it decoding frames, most of them not kept)")

        # 7. Extrapolation.
        minutes = 1000 * 8 * ms_per_clip_sec / 1000 / 60
        print(f"per 1K clips of 8 s: {minutes:.1f} min on this machine (arithmetic: 1000 clips x 8 s x "
              f"{ms_per_clip_sec:.1f} ms per clip-second = {1000 * 8 * ms_per_clip_sec / 1000:.0f} s "
              f"= {minutes:.1f} min; "
              f"{width}x{height} mp4v at {args.src_fps:g} fps, one process, files in the page cache)")


if __name__ == "__main__":
    main()
