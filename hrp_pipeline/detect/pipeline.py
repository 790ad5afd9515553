"""Run ``detect``: every clip through the chosen detector, cached per clip, in worker processes."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import pandas as pd

from hrp_pipeline import atomic, contract, per_clip
from hrp_pipeline.data import load_clips, read_detections
from hrp_pipeline.detect.base import ClipInfo, Detector, to_columns
from hrp_pipeline.detect.cache import DetectionCache, cache_key
from hrp_pipeline.detect.metrics import by_group, detection_metrics, with_source
from hrp_pipeline.detect.types import ClipDetections


#: Prefixes of the ``skipped`` reasons that mean "the detector could not tell" (frames without a
#: trustworthy hand): they make up the implausible-frame share the run is checked against.
CANNOT_TELL = ("implausible", "cannot_tell")


@dataclass
class DetectSummary:
    detector: str
    n_clips: int = 0
    cache_hits: int = 0
    cache_misses: int = 0
    n_hands: int = 0
    skipped: Counter = field(default_factory=Counter)
    warnings: list[str] = field(default_factory=list)
    n_frames: int = 0
    #: Per clip: frames with an implausible detection dropped, or where the detector could not tell
    #: (reasons ``implausible_*``, ``cannot_tell_*``).
    implausible: dict[str, int] = field(default_factory=dict)
    max_implausible_share: float = 0.2

    def as_dict(self) -> dict:
        # Cache hits and misses are printed, not stored: the output depends on the data only, so
        # DVC sees the same hash whether or not the cache was warm.
        return {
            "detector": self.detector,
            "n_clips": self.n_clips,
            "n_hand_detections": self.n_hands,
            "skipped": dict(sorted(self.skipped.items())),
            "warnings": self.warnings,
            **self.plausibility(),
        }

    def plausibility(self) -> dict:
        """Share of frames with implausible detections dropped, and the clips far above the run."""
        frames = sum(self.implausible.values())
        share = min(1.0, frames / self.n_frames) if self.n_frames else 0.0
        return {
            "implausible_frame_share": share,
            "implausible_clips": {clip: n for clip, n in self.implausible.items() if n},
            "plausibility_warnings": ([
                f"{share:.1%} of frames had implausible detections dropped or no trustworthy hand (threshold "
                f"detect.max_implausible_share = {self.max_implausible_share:.0%}): the detector could not "
                f"tell hands from the background there (see skipped: {self.implausible_reasons()})"]
                if share > self.max_implausible_share else []),
        }

    def implausible_reasons(self) -> str:
        reasons = {k: v for k, v in sorted(self.skipped.items()) if k.startswith(CANNOT_TELL)}
        return ", ".join(f"{k} {v}" for k, v in reasons.items()) or "none"

    def lines(self) -> list[str]:
        lines = [f"detect ({self.detector}): {self.n_clips} clips, {self.n_hands} hand detections"]
        if self.cache_hits or self.cache_misses:  # a merge looks nothing up
            lines.append(f"cache: {self.cache_hits} hits, {self.cache_misses} misses (detected now)")
        if self.skipped:
            lines.append("skipped: " + ", ".join(f"{k} {v}" for k, v in sorted(self.skipped.items())))
        lines.extend(f"warning: {w}" for w in self.warnings)
        worst = sorted(((n, c) for c, n in self.implausible.items() if n), reverse=True)[:5]
        if worst:
            lines.append("most implausible frames: " + ", ".join(f"{c} {n}" for n, c in worst))
        return lines


@dataclass
class _Worker:
    """What each worker process needs (parallel.map_in_workers' context); it opens the store itself."""

    detector: Detector
    clips_dir: str
    cache_root: str

    @cached_property
    def store(self):
        return load_clips(self.clips_dir)

    @cached_property
    def cache(self) -> DetectionCache:
        return DetectionCache(Path(self.cache_root))


def _detect_and_cache(worker: _Worker, job: tuple[ClipInfo, str]) -> str:
    clip, key = job
    worker.cache.put(key, worker.detector.detect(clip, worker.store))
    return clip.clip_id


@dataclass
class _ClipResult:
    """One clip's detections as table columns, and what the detector skipped there."""

    columns: dict[str, list]
    skipped: Counter


class _DetectStage(per_clip.PerClipStage[ClipInfo, _ClipResult]):
    """``detect`` for :func:`hrp_pipeline.per_clip.run`: the cache first, the detector for the rest."""

    name = "detect"
    work = _detect_and_cache

    def __init__(self, detector: Detector, clips_dir: Path, out_dir: Path, cache_dir: Path | None, workers: int,
                 max_hand_box_share: float, max_implausible_share: float) -> None:
        super().__init__(out_dir, workers)
        self.detector, self.clips_dir, self.cache_dir = detector, Path(clips_dir), cache_dir
        self.max_hand_box_share, self.max_implausible_share = max_hand_box_share, max_implausible_share
        self.clips = [ClipInfo.from_row(row) for _, row in load_clips(clips_dir).manifest.iterrows()]
        self.summary = DetectSummary(detector.name, max_implausible_share=max_implausible_share)
        self.summary.warnings.extend(detector.check_inputs(self.clips))  # before the first frame
        self.keys: dict[str, str] = {}

    def items(self) -> list[ClipInfo]:
        return self.clips

    def item_id(self, clip: ClipInfo) -> str:
        return clip.clip_id

    def fingerprint(self) -> tuple:
        detector = self.detector
        return (detector.name, detector.code_version, detector.cache_config(),
                [(c.clip_id, c.content_hash) for c in self.clips], self.max_hand_box_share, self.max_implausible_share)

    def context(self) -> _Worker:
        return _Worker(self.detector, str(self.clips_dir), str(self.cache_dir))

    @cached_property
    def cache(self) -> DetectionCache:
        return DetectionCache(self.cache_dir)

    def key(self, clip: ClipInfo) -> str:
        """The clip's cache key (computed once: it may hash the detector's input files)."""
        if clip.clip_id not in self.keys:
            self.keys[clip.clip_id] = cache_key(self.detector, clip)
        return self.keys[clip.clip_id]

    def pending(self, clips: list[ClipInfo]) -> list[ClipInfo]:
        """The clips the cache lacks."""
        misses = [clip for clip in clips if self.key(clip) not in self.cache]
        self.summary.cache_misses, self.summary.cache_hits = len(misses), len(clips) - len(misses)
        return misses

    def describe(self, misses: list[ClipInfo]) -> str:
        return f"detect ({self.detector.name}): {len(misses)} clips to detect, {self.summary.cache_hits} cached"

    def job(self, clip: ClipInfo) -> tuple[ClipInfo, str]:
        return clip, self.key(clip)

    def collect(self, clips: list[ClipInfo], done) -> list[_ClipResult]:
        for _ in done:  # the workers put each missing clip into the cache
            pass
        results = []
        for clip in clips:
            detections = drop_implausible(self.cache.get(self.key(clip), clip.clip_id), clip.frame_hw,
                                          self.max_hand_box_share)
            results.append(_ClipResult(to_columns(detections), detections.skipped))
        return results

    def _summarise(self, clips: list[ClipInfo], results: list[_ClipResult]) -> DetectSummary:
        summary = self.summary
        summary.n_clips = len(clips)
        for clip, result in zip(clips, results):
            summary.n_hands += len(result.columns["clip_id"])
            summary.skipped.update(result.skipped)
            summary.n_frames += clip.n_frames
            summary.implausible[clip.clip_id] = min(clip.n_frames, sum(
                n for reason, n in result.skipped.items() if reason.startswith(CANNOT_TELL)))
        return summary

    def write(self, clips: list[ClipInfo], results) -> DetectSummary:
        results = list(results)
        summary = self._summarise(clips, results)
        with atomic.atomic_directory(self.root) as tmp:
            layout = contract.DetectionsLayout(tmp)
            contract.write_table(layout.part(), "detections", _concat([r.columns for r in results]), _made_from(clips))
            contract.write_json(layout.summary, summary.as_dict())
        return summary

    def write_part(self, shard_index: int, num_shards: int, clips: list[ClipInfo], results) -> tuple[dict, DetectSummary]:
        results = list(results)
        layout = contract.DetectionsLayout(self.root)
        layout.root.mkdir(parents=True, exist_ok=True)
        contract.write_table(layout.part(shard_index, num_shards), "detections", _concat([r.columns for r in results]),
                             _made_from(clips))
        return {"skipped": [dict(r.skipped) for r in results]}, self._summarise(clips, results)

    def read_part(self, record: dict, num_shards: int) -> list[_ClipResult]:
        table = contract.read_table(contract.DetectionsLayout(self.root).part(record["shard_index"], num_shards),
                                    "detections").to_pandas()
        rows = dict(tuple(table.groupby("clip_id", sort=False)))
        names = contract.DETECTIONS_SCHEMA.names
        empty = {name: [] for name in names}
        return [_ClipResult({name: [_plain(v) for v in rows[clip_id][name]] for name in names} if clip_id in rows
                            else empty, Counter(skipped))
                for clip_id, skipped in zip(record["item_ids"], record["skipped"])]


def _made_from(clips: list[ClipInfo]) -> dict[str, str]:
    """The clips a detections part records it was made from (``data.check_made_from`` reads it)."""
    return contract.clips_metadata([c.clip_id for c in clips], [c.content_hash for c in clips])


def run_detect(
    detector: Detector,
    clips_dir: Path,
    out_dir: Path,
    cache_dir: Path,
    workers: int = 1,
    shard_index: int = 0,
    num_shards: int = 1,
    max_hand_box_share: float = 0.5,
    max_implausible_share: float = 0.2,
    merge: bool = False,
) -> DetectSummary:
    """Detect every clip (cache first) into ``out_dir``: one run, one shard of ``num_shards`` or,
    with ``merge``, the merge of their parts (:mod:`hrp_pipeline.per_clip`).

    A single run (``num_shards=1``) replaces ``out_dir`` atomically. A shard run writes only its
    own part file and its record into ``out_dir`` (atomically), so the shards of a job array can
    share it; the merge then writes what the single run writes. Raises
    :class:`~hrp_pipeline.shards.ShardError` when a merge finds a part missing, duplicated, or
    from other clips or params.
    """
    stage = _DetectStage(detector, clips_dir, out_dir, cache_dir, workers, max_hand_box_share, max_implausible_share)
    return per_clip.run(stage, shard_index, num_shards, merge)


def _plain(value):
    """A cell read back from Parquet as the Python value the detector wrote (lists, not arrays)."""
    return value.tolist() if hasattr(value, "tolist") else value


def drop_implausible(detections: ClipDetections, frame_hw: tuple[int, int], max_hand_box_share: float) -> ClipDetections:
    """Any detector's output without hands whose box covers more than ``max_hand_box_share`` of the frame.

    Applied after the cache (the cache keeps what the detector said), counted as
    ``implausible_hand_box`` in ``skipped``.
    """
    limit = max_hand_box_share * frame_hw[0] * frame_hw[1]
    kept = [h for h in detections.hands if (h.box[2] - h.box[0] + 1) * (h.box[3] - h.box[1] + 1) <= limit]
    if len(kept) == len(detections.hands):
        return detections
    skipped = detections.skipped.copy()
    skipped["implausible_hand_box"] += len(detections.hands) - len(kept)
    return ClipDetections(detections.clip_id, kept, skipped)


def _concat(parts: list[dict[str, list]]) -> dict[str, list]:
    names = contract.DETECTIONS_SCHEMA.names
    return {name: [v for part in parts for v in part[name]] for name in names}


def write_detect_metrics(detections_dir: Path, clips_dir: Path, path: Path) -> dict | None:
    """Accuracy against the synthetic ground truth into ``path`` (JSON); None without ground truth.

    The file is written either way, so that DVC always finds its metrics output.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    store = load_clips(clips_dir)
    summary_path = contract.DetectionsLayout(Path(detections_dir)).summary
    run = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    plausibility = {k: run[k] for k in ("skipped", "implausible_frame_share", "implausible_clips") if k in run}
    if not store.layout.ground_truth.exists():
        contract.write_json(path, {"ground_truth": False, "note": "the clips have no ground truth (not synthetic)",
                                   **plausibility})
        return None
    detections, truth = read_detections(detections_dir, clips_dir), with_source(store.ground_truth(), store.manifest)
    result = detection_metrics(detections, truth)
    groups = by_group(truth, lambda ids: detection_metrics(detections[detections.clip_id.isin(ids)],
                                                           truth[truth.clip_id.isin(ids)]))
    contract.write_json(path, {"ground_truth": True, **result, **plausibility, **groups})
    return result


def collect(detections: list[ClipDetections]) -> pd.DataFrame:
    """A list of per-clip detections as one DataFrame with the table's columns."""
    return pd.DataFrame(_concat([to_columns(d) for d in detections]))
