"""Run ``ingest``: decode or generate every clip, then write frames, manifest and rejects."""

from __future__ import annotations

import dataclasses
import hashlib
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hrp_pipeline import contract
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.ingest.sources import ClipSpec, ListingReject, list_ego4d, list_video_dir
from hrp_pipeline.ingest.synthetic import ClipTruth, generate_clip
from hrp_pipeline.ingest.video import ClipRejected, decode_interval
from hrp_pipeline.parallel import map_in_workers


class IngestError(RuntimeError):
    """Nothing usable remained: the stage fails instead of writing an empty output."""


def content_hash(frames: np.ndarray) -> str:
    """sha256 of the decoded frames (shape and bytes): later stages key their caches on it."""
    digest = hashlib.sha256(repr(frames.shape).encode())
    digest.update(np.ascontiguousarray(frames).data)
    return digest.hexdigest()


@dataclass
class IngestSummary:
    source: str
    n_clips: int = 0
    n_frames: int = 0
    rejected: Counter = field(default_factory=Counter)
    ego4d_filtered: int = 0
    clips_by_source: Counter = field(default_factory=Counter)

    def as_dict(self) -> dict:
        return {
            "source": self.source,
            "n_clips": self.n_clips,
            "n_frames": self.n_frames,
            "n_rejected": sum(self.rejected.values()),
            "rejected_by_reason": dict(sorted(self.rejected.items())),
            "ego4d_filtered_actions": self.ego4d_filtered,
            "clips_by_source": dict(self.clips_by_source),
        }

    def lines(self) -> list[str]:
        lines = [f"ingest ({self.source}): kept {self.n_clips} clips, {self.n_frames} frames"]
        if len(self.clips_by_source) > 1:
            lines.append("clips by source: " + ", ".join(f"{s} {n}" for s, n in self.clips_by_source.items()))
        if self.rejected:
            reasons = ", ".join(f"{reason} {count}" for reason, count in sorted(self.rejected.items()))
            lines.append(f"rejected {sum(self.rejected.values())} clips: {reasons}")
        if self.ego4d_filtered:
            lines.append(f"filtered {self.ego4d_filtered} Ego4D actions flagged rejected/invalid by annotators")
        return lines


@dataclass(frozen=True)
class _Clip:
    clip_id: str
    source: str
    video_path: str | None
    start_sec: float
    end_sec: float
    frames: np.ndarray
    truth: ClipTruth | None = None


def _resolve(path: str, base_dir: Path) -> Path:
    p = Path(path)
    return p if p.is_absolute() else base_dir / p


def _list_specs(config: IngestConfig, source: str, base_dir: Path) -> tuple[list[ClipSpec], list[ListingReject], int]:
    if source == "video_dir":
        csv_path = _resolve(config.video_dir.clips_csv, base_dir) if config.video_dir.clips_csv else None
        specs, rejects = list_video_dir(_resolve(config.video_dir.path, base_dir), csv_path)
        return specs, rejects, 0
    return list_ego4d(
        _resolve(config.ego4d.root, base_dir),
        _resolve(config.ego4d.annotations, base_dir) if config.ego4d.annotations else None,
        config.ego4d.video_subdir,
    )


def _iter_clips(config: IngestConfig, base_dir: Path, summary: IngestSummary, rejects: list[dict]) -> Iterator[_Clip]:
    """Every clip of the configured source(s), in plan order; rejects are appended as they happen."""
    for source, count in config.plan():
        yield from _iter_source(config, source, count, base_dir, summary, rejects)


def _iter_source(config: IngestConfig, source: str, count: int | None, base_dir: Path, summary: IngestSummary,
                 rejects: list[dict]) -> Iterator[_Clip]:
    """The clips of one source: ``count`` of them (None: its own n_clips, or all it lists)."""
    if source == "synthetic":
        synthetic = config.synthetic
        if synthetic.backgrounds:  # a relative folder is relative to the repository root
            synthetic = replace(synthetic, backgrounds=str(_resolve(synthetic.backgrounds, base_dir)))
        n = synthetic.n_clips if count is None else count
        for index in tqdm(range(n), desc="ingest: generating synthetic clips", unit="clip"):
            clip = generate_clip(synthetic, index)
            duration = len(clip.frames) / config.fps
            yield _Clip(clip.clip_id, "synthetic", None, 0.0, duration, clip.frames, clip.truth)
        return
    if source == "sim_play":
        play = sim_play_config(config)
        n = play.n_clips if count is None else count
        jobs = [(play, index) for index in range(n)]
        for clip_id, frames, truth in map_in_workers(_generate_sim_play, jobs, config.workers,
                                                     "ingest: rendering sim_play clips"):
            yield _Clip(clip_id, "sim_play", None, 0.0, len(frames) / config.fps, frames, truth)
        return
    specs, listing_rejects, filtered = _list_specs(config, source, base_dir)
    summary.ego4d_filtered += filtered
    if count is not None:
        specs = specs[:count]
    for reject in listing_rejects:
        rejects.append(_reject_row(reject.clip_id, reject.source, reject.video_path, reject.start_sec,
                                   reject.end_sec, reject.reason, reject.detail))
    jobs = [(spec, config.fps, config.frame_size) for spec in specs]
    for spec, decoded, reject in map_in_workers(_decode, jobs, config.workers,
                                                f"ingest: decoding {source} clips"):
        if reject is not None:
            rejects.append(_reject_row(spec.clip_id, spec.source, spec.video_path, spec.start_sec, spec.end_sec,
                                       *reject))
            continue
        frames, start, end = decoded
        yield _Clip(spec.clip_id, spec.source, str(spec.video_path), start, end, frames)


def sim_play_config(config: IngestConfig):
    """The :class:`~hrp_pipeline.ingest.sim_play.SimPlayConfig` of ``config`` (imports MuJoCo)."""
    from hrp_pipeline.ingest.sim_play import SimPlayConfig

    return SimPlayConfig(frame_size=config.frame_size, **dataclasses.asdict(config.sim_play))


def _generate_sim_play(job):
    """One sim_play clip (in a worker process when ``ingest.workers`` > 1)."""
    from hrp_pipeline.ingest.sim_play import generate_clip as generate_sim_play

    clip = generate_sim_play(*job)
    return clip.clip_id, clip.frames, clip.truth


def _decode(job: tuple[ClipSpec, float, tuple[int, int]]):
    """One clip's frames (in a worker process when ``ingest.workers`` > 1), or (reason, detail)."""
    spec, fps, frame_size = job
    try:
        return spec, decode_interval(spec.video_path, spec.start_sec, spec.end_sec, fps, frame_size), None
    except ClipRejected as err:
        return spec, None, (err.reason, err.detail)


def _reject_row(clip_id, source, video_path, start_sec, end_sec, reason, detail) -> dict:
    assert reason in contract.REJECT_REASONS, reason
    return {
        "clip_id": clip_id,
        "source": source,
        "video_path": None if video_path is None else str(video_path),
        "start_sec": start_sec,
        "end_sec": end_sec,
        "reason": reason,
        "detail": detail,
    }


def append_truth_rows(clip_id: str, truth: ClipTruth, columns: dict[str, list]) -> None:
    n = len(truth.contact_state)
    columns["clip_id"].extend([clip_id] * n)
    columns["frame_index"].extend(range(n))
    columns["plane_to_frame"].extend(h.reshape(9).tolist() for h in truth.plane_to_frame)
    columns["wrist_xy"].extend(truth.wrist_xy.tolist())
    columns["hand_box"].extend(truth.hand_box.tolist())
    columns["hand_side"].extend([int(truth.hand_side)] * n)
    columns["contact_state"].extend(truth.contact_state.tolist())
    columns["object_box"].extend(truth.object_box.tolist())
    columns["contact_frame"].extend([int(truth.contact_frame)] * n)
    columns["contact_points"].extend(points.tolist() for points in truth.contact_points)
    columns["skin_band"].extend([truth.skin_band] * n)
    columns["skin_rgb"].extend([[float(v) for v in truth.skin_rgb]] * n)
    columns["background"].extend([truth.background] * n)
    columns["background_kind"].extend([truth.background_kind] * n)


def run_ingest(config: IngestConfig, out_dir: Path, base_dir: Path = Path(".")) -> IngestSummary:
    """Ingest every clip of ``config.source`` (or of the ``config.sources`` mix) into ``out_dir``, atomically.

    Relative paths in ``config`` are taken relative to ``base_dir`` (the repository root).
    Raises :class:`IngestError` when no clip is usable.
    """
    summary = IngestSummary("+".join(config.source_names))
    seen: set[str] = set()
    rejects: list[dict] = []
    manifest = {name: [] for name in contract.MANIFEST_SCHEMA.names}
    truth = {name: [] for name in contract.GROUND_TRUTH_SCHEMA.names}
    height, width = config.frame_size
    with contract.atomic_directory(Path(out_dir)) as tmp:
        layout = contract.ClipsLayout(tmp)
        writer = contract.FrameStoreWriter(layout.frames, height, width, config.frame_store_codec)
        for clip in _iter_clips(config, Path(base_dir), summary, rejects):
            if clip.clip_id in seen:  # two sources listing the same id: keep the first
                rejects.append(_reject_row(clip.clip_id, clip.source, clip.video_path, clip.start_sec, clip.end_sec,
                                           "bad_annotation", f"clip_id {clip.clip_id!r} already came from another source"))
                continue
            seen.add(clip.clip_id)
            if len(clip.frames) <= config.future_offset:
                rejects.append(_reject_row(
                    clip.clip_id, clip.source, clip.video_path, clip.start_sec, clip.end_sec, "too_short",
                    f"{len(clip.frames)} frames at {config.fps:g} fps, the label horizon future_offset "
                    f"needs more than {config.future_offset}",
                ))
                continue
            offset = writer.append(clip.frames)
            row = {
                "clip_id": clip.clip_id,
                "source": clip.source,
                "video_path": clip.video_path,
                "start_sec": clip.start_sec,
                "end_sec": clip.end_sec,
                "fps": config.fps,
                "n_frames": len(clip.frames),
                "frame_offset": offset,
                "height": height,
                "width": width,
                "content_hash": content_hash(writer.stored(clip.frames)),  # as read back
            }
            for name, value in row.items():
                manifest[name].append(value)
            if clip.truth is not None:
                append_truth_rows(clip.clip_id, clip.truth, truth)
            summary.n_clips += 1
            summary.n_frames += len(clip.frames)
            summary.clips_by_source[clip.source] += 1
        summary.rejected = Counter(r["reason"] for r in rejects)
        if summary.n_clips == 0:
            examples = "; ".join(f"{r['clip_id'] or r['video_path']}: {r['detail']}" for r in rejects[:5])
            raise IngestError(
                f"ingest ({summary.source}) found no usable clip ({len(rejects)} rejected). "
                f"First reasons: {examples or 'the source lists no clips'}"
            )
        writer.close()
        contract.write_table(layout.manifest, "manifest", manifest)
        contract.write_table(layout.rejects, "rejects", {n: [r[n] for r in rejects] for n in contract.REJECTS_SCHEMA.names})
        if truth["clip_id"]:  # the generated sources' clips (a mix with real video: only theirs)
            contract.write_table(layout.ground_truth, "ground_truth", truth)
        contract.write_json(layout.summary, summary.as_dict())
    return summary
