"""Run ``ingest``: decode or generate every clip, then write frames, manifest and rejects."""

from __future__ import annotations

import dataclasses
import hashlib
import heapq
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from functools import cached_property, partial
from pathlib import Path

import numpy as np

from hrp_pipeline import atomic, contract, per_clip, zarr_stores
from hrp_pipeline.config import result_fields
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.ingest.sources import ClipSpec, ListingReject, list_ego4d, list_video_dir
from hrp_pipeline.worlds.synthetic import generate_clip
from hrp_pipeline.worlds.truth import ClipTruth
from hrp_pipeline.ingest.video import ClipRejected, decode_interval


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
    """A clip made by a worker (a single run's result; a merge reads :class:`_PartClip` instead)."""

    clip_id: str
    source: str
    video_path: str | None
    start_sec: float
    end_sec: float
    frames: np.ndarray
    truth: ClipTruth | None = None

    def meta(self) -> dict:
        return {"clip_id": self.clip_id, "source": self.source, "video_path": self.video_path,
                "start_sec": self.start_sec, "end_sec": self.end_sec, "n_frames": len(self.frames)}

    def pixels(self) -> np.ndarray:
        return self.frames

    def truth_writer(self) -> Callable[[dict], None] | None:
        return None if self.truth is None else partial(append_truth_rows, self.clip_id, self.truth)


@dataclass(frozen=True)
class _PartClip:
    """A clip of a shard's part, read back by the merge (frames only if the clip is kept)."""

    meta_: dict
    frames: Callable[[], np.ndarray]
    truth_rows: dict[str, list] | None

    def meta(self) -> dict:
        return self.meta_

    def pixels(self) -> np.ndarray:
        return self.frames()

    def truth_writer(self) -> Callable[[dict], None] | None:
        return None if self.truth_rows is None else partial(_extend, self.truth_rows)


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


@dataclass(frozen=True)
class _Candidate:
    """One clip a source will try to produce: its place in the run (``key``) and how to make it."""

    key: tuple[int, int, int]  # (source position in the plan, 1, position in the source)
    source: str
    index: int  # synthetic/sim_play clip index, or position in the listing
    spec: ClipSpec | None = None

    def describe(self) -> tuple:
        spec = self.spec
        return self.key, self.source, None if spec is None else (spec.clip_id, str(spec.video_path),
                                                                 spec.start_sec, spec.end_sec)


def _list_candidates(config: IngestConfig, base_dir: Path, summary: IngestSummary) -> tuple[list[_Candidate], list]:
    """Every clip of the configured source(s) in plan order, and the listing's rejects as
    ``(key, row)`` (key ``(source position, 0, position)``: before the source's own clips)."""
    candidates: list[_Candidate] = []
    listing_rejects: list[tuple[tuple[int, int, int], dict]] = []
    for position, (source, count) in enumerate(config.plan()):
        if source in ("synthetic", "sim_play"):
            own = config.synthetic.n_clips if source == "synthetic" else config.sim_play.n_clips
            n = own if count is None else count
            candidates.extend(_Candidate((position, 1, i), source, i) for i in range(n))
            continue
        specs, rejects, filtered = _list_specs(config, source, base_dir)
        summary.ego4d_filtered += filtered
        if count is not None:
            specs = specs[:count]
        listing_rejects.extend(((position, 0, j), _reject_row(r.clip_id, r.source, r.video_path, r.start_sec,
                                                              r.end_sec, r.reason, r.detail))
                               for j, r in enumerate(rejects))
        candidates.extend(_Candidate((position, 1, i), source, i, spec) for i, spec in enumerate(specs))
    return candidates, listing_rejects


@dataclass
class _Maker:
    """What each worker process needs to make a clip (parallel.map_in_workers' context)."""

    config: IngestConfig
    base_dir: str

    @cached_property
    def synthetic(self):
        synthetic = self.config.synthetic
        if synthetic.backgrounds:  # a relative folder is relative to the repository root
            synthetic = replace(synthetic, backgrounds=str(_resolve(synthetic.backgrounds, Path(self.base_dir))))
        return synthetic

    @cached_property
    def sim_play(self):
        return sim_play_config(self.config)


def _make_clip(maker: _Maker, candidate: _Candidate) -> _Clip | dict:
    """One candidate's clip (generated or decoded), or its reject row."""
    config = maker.config
    if candidate.source == "synthetic":
        clip = generate_clip(maker.synthetic, candidate.index)
        return _Clip(clip.clip_id, "synthetic", None, 0.0, len(clip.frames) / config.fps, clip.frames, clip.truth)
    if candidate.source == "sim_play":
        from hrp_pipeline.worlds.sim_play import generate_clip as generate_sim_play

        clip = generate_sim_play(maker.sim_play, candidate.index)
        return _Clip(clip.clip_id, "sim_play", None, 0.0, len(clip.frames) / config.fps, clip.frames, clip.truth)
    spec = candidate.spec
    try:
        frames, start, end = decode_interval(spec.video_path, spec.start_sec, spec.end_sec, config.fps,
                                             config.frame_size)
    except ClipRejected as err:
        return _reject_row(spec.clip_id, spec.source, spec.video_path, spec.start_sec, spec.end_sec, err.reason,
                           err.detail)
    return _Clip(spec.clip_id, spec.source, str(spec.video_path), start, end, frames)


def sim_play_config(config: IngestConfig):
    """The :class:`~hrp_pipeline.worlds.sim_play.SimPlayConfig` of ``config`` (imports MuJoCo)."""
    from hrp_pipeline.worlds.sim_play import SimPlayConfig

    return SimPlayConfig(frame_size=config.frame_size, **dataclasses.asdict(config.sim_play))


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


class _Output:
    """What a single run writes, fed clip by clip in run order (by the run itself or a merge)."""

    def __init__(self, config: IngestConfig, summary: IngestSummary, root: Path) -> None:
        self.config, self.summary = config, summary
        self.layout = contract.ClipsLayout(root)
        self.writer = zarr_stores.FrameStoreWriter(self.layout.frames, *config.frame_size, config.frame_store_codec)
        self.seen: set[str] = set()
        self.rejects: list[dict] = []
        self.manifest = {name: [] for name in contract.MANIFEST_SCHEMA.names}
        self.truth = {name: [] for name in contract.GROUND_TRUTH_SCHEMA.names}

    def reject(self, row: dict) -> None:
        self.rejects.append(row)

    def clip(self, meta: dict, frames: Callable[[], np.ndarray], truth: Callable[[dict], None] | None) -> None:
        """One clip (``meta``: manifest fields but the store's and the hash; ``frames()`` only if it is kept)."""
        config, n = self.config, meta["n_frames"]
        where = (meta["clip_id"], meta["source"], meta["video_path"], meta["start_sec"], meta["end_sec"])
        if meta["clip_id"] in self.seen:  # two sources listing the same id: keep the first
            self.reject(_reject_row(*where, "bad_annotation",
                                    f"clip_id {meta['clip_id']!r} already came from another source"))
            return
        self.seen.add(meta["clip_id"])
        if n <= config.future_offset:
            self.reject(_reject_row(*where, "too_short", f"{n} frames at {config.fps:g} fps, the label horizon "
                                                         f"future_offset needs more than {config.future_offset}"))
            return
        pixels = frames()
        row = {**meta, "fps": config.fps, "frame_offset": self.writer.append(pixels),
               "height": config.frame_size[0], "width": config.frame_size[1],
               "content_hash": content_hash(self.writer.stored(pixels))}  # as read back
        for name, values in self.manifest.items():
            values.append(row[name])
        if truth is not None:
            truth(self.truth)
        self.summary.n_clips += 1
        self.summary.n_frames += n
        self.summary.clips_by_source[meta["source"]] += 1

    def close(self) -> None:
        """Write the tables (raises :class:`IngestError` when no clip is usable)."""
        summary, rejects, layout = self.summary, self.rejects, self.layout
        summary.rejected = Counter(r["reason"] for r in rejects)
        if summary.n_clips == 0:
            examples = "; ".join(f"{r['clip_id'] or r['video_path']}: {r['detail']}" for r in rejects[:5])
            raise IngestError(
                f"ingest ({summary.source}) found no usable clip ({len(rejects)} rejected). "
                f"First reasons: {examples or 'the source lists no clips'}"
            )
        self.writer.close()
        contract.write_table(layout.manifest, "manifest", self.manifest)
        contract.write_table(layout.rejects, "rejects", {n: [r[n] for r in rejects] for n in contract.REJECTS_SCHEMA.names})
        if self.truth["clip_id"]:  # the generated sources' clips (a mix with real video: only theirs)
            contract.write_table(layout.ground_truth, "ground_truth", self.truth)
        contract.write_json(layout.summary, summary.as_dict())


class _IngestStage(per_clip.PerClipStage[_Candidate, "_Clip | _PartClip | dict"]):
    """``ingest`` for :func:`hrp_pipeline.per_clip.run`: one candidate clip per item; the listing's
    own rejects join the output in their place, in the single run and in the merge alike."""

    name = "ingest"
    work = _make_clip

    def __init__(self, config: IngestConfig, out_dir: Path, base_dir: Path) -> None:
        super().__init__(out_dir, config.workers)
        self.config, self.base_dir = config, Path(base_dir)
        self.summary = IngestSummary("+".join(config.source_names))
        self._check_generators()
        self.candidates, self.listing_rejects = _list_candidates(config, self.base_dir, self.summary)

    def _check_generators(self) -> None:
        """What the generated sources will need, checked before the first clip (an IngestError)."""
        maker = self.context()
        try:
            if "synthetic" in self.config.source_names and maker.synthetic.backgrounds:
                from hrp_pipeline.worlds.photos import user_photos

                user_photos(maker.synthetic.backgrounds)
            if "sim_play" in self.config.source_names:
                maker.sim_play  # noqa: B018 - builds (and so checks) the SimPlayConfig
        except (ValueError, TypeError) as err:
            raise IngestError(f"ingest: {err}") from err

    def items(self) -> list[_Candidate]:
        return self.candidates

    def item_id(self, candidate: _Candidate) -> str:
        return str(list(candidate.key))

    def fingerprint(self) -> tuple:
        return (result_fields(self.config, "workers"), [c.describe() for c in self.candidates],
                self.listing_rejects)

    def describe(self, candidates) -> str:
        return f"ingest ({self.summary.source}): making {len(candidates)} clips"

    def context(self) -> _Maker:
        return _Maker(self.config, str(self.base_dir))

    def write(self, candidates: list[_Candidate], results) -> IngestSummary:
        """The run's clips and rejects in run order (raises :class:`IngestError` when no clip is usable)."""
        events = heapq.merge(self.listing_rejects, ((c.key, r) for c, r in zip(candidates, results)),
                             key=lambda event: event[0])
        with atomic.atomic_directory(self.root) as tmp:
            output = _Output(self.config, self.summary, tmp)
            for _, result in events:
                if isinstance(result, dict):
                    output.reject(result)
                else:
                    output.clip(result.meta(), result.pixels, result.truth_writer())
            output.close()
        return self.summary

    def write_part(self, shard_index: int, num_shards: int, candidates: list[_Candidate], results
                   ) -> tuple[dict, IngestSummary]:
        """This shard's clips into ``out_dir/ingest-shard-IIIII-of-NNNNN`` (frames and truth of every clip
        long enough to keep). The part's frames are lossless whatever ``ingest.frame_codec`` says:
        the merge compresses them once, as the single run does, so that a lossy codec is applied
        once and gives the single run's bytes."""
        config, summary, events = self.config, self.summary, []
        with atomic.atomic_directory(contract.ClipsLayout(self.root).part(shard_index, num_shards)) as tmp:
            layout = contract.ClipsLayout(tmp)
            writer = zarr_stores.FrameStoreWriter(layout.frames, *config.frame_size, zarr_stores.LOSSLESS)
            truth = {name: [] for name in contract.GROUND_TRUTH_SCHEMA.names}
            for result in results:
                if isinstance(result, dict):
                    events.append({"reject": result})
                    summary.rejected[result["reason"]] += 1
                    continue
                event = {"clip": result.meta(), "offset": None}
                if len(result.frames) > config.future_offset:
                    event["offset"] = writer.append(result.frames)
                    if result.truth is not None:
                        append_truth_rows(result.clip_id, result.truth, truth)
                    summary.n_clips += 1
                    summary.n_frames += len(result.frames)
                events.append(event)
            writer.close()
            contract.write_table(layout.ground_truth, "ground_truth", truth)
        return {"events": events}, summary

    def read_part(self, record: dict, num_shards: int) -> Iterator[_PartClip | dict]:
        layout = contract.ClipsLayout(contract.ClipsLayout(self.root).part(record["shard_index"], num_shards))
        frames = zarr_stores.open_frames(layout.frames)
        truth = _truth_by_clip(layout.ground_truth)
        for event in record["events"]:
            if "reject" in event:
                yield event["reject"]
                continue
            meta, start = event["clip"], event["offset"]
            yield _PartClip(meta, lambda a=start, n=meta["n_frames"]: frames[a:a + n], truth.get(meta["clip_id"]))


def run_ingest(config: IngestConfig, out_dir: Path, base_dir: Path = Path("."), shard_index: int = 0,
               num_shards: int = 1, merge: bool = False) -> IngestSummary:
    """Ingest every clip of ``config.source`` (or of the ``config.sources`` mix) into ``out_dir``, atomically.

    Relative paths in ``config`` are taken relative to ``base_dir`` (the repository root).
    Raises :class:`IngestError` when no clip is usable. With ``num_shards`` > 1 this job makes
    only every ``num_shards``-th clip of the listing and writes them as its part of ``out_dir``
    (a folder ``ingest-shard-IIIII-of-NNNNN`` and its record); with ``merge``, the parts are
    written as the single run writes them (:mod:`hrp_pipeline.per_clip`; a
    :class:`~hrp_pipeline.shards.ShardError` when a part is missing, duplicated, or from another
    listing or other params).
    """
    return per_clip.run(_IngestStage(config, out_dir, base_dir), shard_index, num_shards, merge)


def _truth_by_clip(path: Path) -> dict[str, dict[str, list]]:
    table = contract.read_table(path, "ground_truth").to_pydict()
    by_clip: dict[str, dict[str, list]] = {}
    for i, clip_id in enumerate(table["clip_id"]):
        rows = by_clip.setdefault(clip_id, {name: [] for name in table})
        for name, values in table.items():
            rows[name].append(values[i])
    return by_clip


def _extend(rows: dict[str, list], columns: dict[str, list]) -> None:
    for name, values in rows.items():
        columns[name].extend(values)
