"""Run ``extract``: labels for every clip in worker processes, written as Parquet shards."""

from __future__ import annotations

import hashlib
from collections import Counter
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from hrp_pipeline import atomic, contract, per_clip
from hrp_pipeline.config import result_fields
from hrp_pipeline.data import check_made_from, load_clips, read_detections
from hrp_pipeline.detect.metrics import by_group, with_source
from hrp_pipeline.extract.config import ExtractConfig
from hrp_pipeline.extract.coverage import CoverageReport, assess_coverage, pooled_homography_share
from hrp_pipeline.extract.labels import ClipLabels, clip_labels
from hrp_pipeline.extract.qa import label_qa

LABEL_NAMES = ("contact", "hand", "object")


@dataclass
class ExtractSummary:
    n_clips: int = 0
    n_samples: int = 0
    n_frames: int = 0
    n_labels: dict = field(default_factory=dict)
    masked: Counter = field(default_factory=Counter)
    clips_with_contact: int = 0
    n_shards: int = 0
    coverage: dict = field(default_factory=dict)  # CoverageReport.as_dict

    @property
    def warnings(self) -> list[str]:
        """The run is below a coverage threshold (``extract --strict`` fails on these)."""
        return list(self.coverage.get("warnings", []))

    @property
    def notes(self) -> list[str]:
        return list(self.coverage.get("notes", []))

    def as_dict(self) -> dict:
        return {
            "n_clips": self.n_clips,
            "n_frames": self.n_frames,
            "n_samples": self.n_samples,
            "n_shards": self.n_shards,
            "clips_with_contact": self.clips_with_contact,
            **{f"n_{name}_labels": self.n_labels.get(name, 0) for name in LABEL_NAMES},
            **{f"{name}_coverage": (self.n_labels.get(name, 0) / self.n_samples if self.n_samples else 0.0)
               for name in LABEL_NAMES},
            "masked_by_reason": dict(sorted(self.masked.items())),
            **self.coverage,
        }

    def _share(self, name: str) -> float:
        return self.n_labels.get(name, 0) / self.n_samples if self.n_samples else 0.0

    def lines(self) -> list[str]:
        d = self.as_dict()
        return [
            f"extract: {self.n_samples} samples from {self.n_clips} clips ({self.n_frames} frames), "
            f"{self.n_shards} shard(s); {self.clips_with_contact} clips with contact",
            "labels: " + ", ".join(f"{name} {d[f'n_{name}_labels']} ({self._share(name):.0%})" for name in LABEL_NAMES),
            *([f"homography on {d['homography_share']:.1%} of frame pairs; {d['n_degraded_clips']} degraded clips"]
              if self.coverage else []),
            *[f"  degraded {clip}: {why}" for clip, why in list(d.get("degraded_clips", {}).items())[:10]],
        ]


@dataclass
class _Worker:
    """What each worker process needs (parallel.map_in_workers' context); it opens the store itself."""

    clips_dir: str
    config: ExtractConfig

    @cached_property
    def store(self):
        return load_clips(self.clips_dir)


def _extract_clip(worker: _Worker, job: tuple[str, pd.DataFrame, np.ndarray | None]) -> ClipLabels:
    clip_id, detections, truth = job
    return clip_labels(clip_id, worker.store.frames(clip_id), detections, worker.config, truth)


class _ExtractStage(per_clip.PerClipStage[str, ClipLabels]):
    """``extract`` for :func:`hrp_pipeline.per_clip.run`: one clip's labels per item."""

    name = "extract"
    work = _extract_clip

    def __init__(self, config: ExtractConfig, clips_dir: Path, detections_dir: Path, out_dir: Path,
                 metrics_path: Path, qa_path: Path) -> None:
        super().__init__(out_dir, config.workers)
        self.config, self.clips_dir, self.detections_dir = config, Path(clips_dir), Path(detections_dir)
        self.metrics_path, self.qa_path = Path(metrics_path), Path(qa_path)
        self.inputs = _Inputs.read(clips_dir, detections_dir)
        self.quality: dict | None = None

    def items(self) -> list[str]:
        return list(self.inputs.store.clip_ids)

    def item_id(self, clip_id: str) -> str:
        return clip_id

    def fingerprint(self) -> tuple:
        detections = [hashlib.sha256(p.read_bytes()).hexdigest()
                      for p in contract.DetectionsLayout(self.detections_dir).parts()]
        manifest = self.inputs.store.manifest
        return result_fields(self.config, "workers"), list(zip(manifest.clip_id, manifest.content_hash)), detections

    def describe(self, clip_ids) -> str:
        return "extract: labelling clips"

    def context(self) -> _Worker:
        return _Worker(str(self.clips_dir), self.config)

    def job(self, clip_id: str) -> tuple:
        inputs = self.inputs
        return clip_id, inputs.detections.get(clip_id, inputs.empty), inputs.planes.get(clip_id)

    def write(self, clip_ids: list[str], results) -> ExtractSummary:
        summary, self.quality = _write_output(self.config, self.inputs, clip_ids, list(results), self.root,
                                              self.metrics_path, self.qa_path)
        return summary

    def write_part(self, shard_index: int, num_shards: int, clip_ids: list[str], results) -> tuple[dict, ExtractSummary]:
        results = list(results)
        layout = contract.LabelsLayout(self.root)
        layout.root.mkdir(parents=True, exist_ok=True)
        names = contract.LABELS_PART_SCHEMA.names
        contract.write_table(layout.part(shard_index, num_shards), "labels_part",
                             {n: [v for r in results for v in r.columns[n]] for n in names})
        clips = [{"n_rows": len(r.columns["clip_id"]), "contact_frame": r.contact_frame, "hand_side": r.hand_side,
                  "counts": dict(r.counts), "homography_errors_px": r.homography_errors_px, "stats": r.stats}
                 for r in results]
        summary = ExtractSummary(n_clips=len(results), n_frames=sum(r.stats["n_frames"] for r in results),
                                 n_samples=sum(c["n_rows"] for c in clips),
                                 n_labels={name: sum(r.stats[f"{name}_labels"] for r in results) for name in LABEL_NAMES},
                                 clips_with_contact=sum(r.contact_frame >= 0 for r in results))
        return {"clips": clips}, summary

    def read_part(self, record: dict, num_shards: int) -> list[ClipLabels]:
        table = contract.read_table(contract.LabelsLayout(self.root).part(record["shard_index"], num_shards),
                                    "labels_part").to_pydict()
        results, start = [], 0
        for clip in record["clips"]:
            stop = start + clip["n_rows"]
            results.append(ClipLabels({name: values[start:stop] for name, values in table.items()},
                                      clip["contact_frame"], clip["hand_side"], Counter(clip["counts"]),
                                      clip["homography_errors_px"], stats=clip["stats"]))
            start = stop
        return results


def run_extract(
    config: ExtractConfig,
    clips_dir: Path,
    detections_dir: Path,
    out_dir: Path,
    metrics_path: Path,
    qa_path: Path,
    shard_index: int = 0,
    num_shards: int = 1,
    merge: bool = False,
) -> tuple[ExtractSummary, dict | None]:
    """Labels for every clip into ``out_dir`` shards; counts and (synthetic) QA as JSON metrics.

    With ``num_shards`` > 1 this job labels only every ``num_shards``-th clip of the manifest and
    writes its part of ``out_dir`` (labels and a record of each clip's counts and statistics), no
    metrics; with ``merge``, the parts are written as the single run writes them
    (:mod:`hrp_pipeline.per_clip`). Returns the summary and the QA (None without ground truth,
    or for a shard). Raises :class:`~hrp_pipeline.shards.ShardError` when a merge finds a part
    missing, duplicated, or from other clips, detections or params.
    """
    stage = _ExtractStage(config, clips_dir, detections_dir, out_dir, metrics_path, qa_path)
    summary = per_clip.run(stage, shard_index, num_shards, merge)
    return summary, stage.quality


@dataclass
class _Inputs:
    """What every run and merge of ``extract`` reads: the clips, detections per clip, ground truth."""

    store: object
    detections: dict[str, pd.DataFrame]
    empty: pd.DataFrame
    truth: pd.DataFrame | None
    planes: dict[str, np.ndarray]

    @classmethod
    def read(cls, clips_dir: Path, detections_dir: Path) -> _Inputs:
        store = load_clips(clips_dir)
        detections = read_detections(detections_dir)
        check_made_from(contract.DetectionsLayout(Path(detections_dir)).parts(), store, str(detections_dir), "detect")
        by_clip = {clip_id: rows.reset_index(drop=True) for clip_id, rows in detections.groupby("clip_id")}
        truth = with_source(store.ground_truth(), store.manifest) if store.layout.ground_truth.exists() else None
        planes = {}
        if truth is not None:
            for clip_id, rows in truth.groupby("clip_id"):
                planes[clip_id] = np.stack([np.asarray(p, float).reshape(3, 3)
                                            for p in rows.sort_values("frame_index").plane_to_frame])
        return cls(store, by_clip, detections.iloc[0:0], truth, planes)


def _write_output(config: ExtractConfig, inputs: _Inputs, clip_ids: list[str], results: list[ClipLabels],
                  out_dir: Path, metrics_path: Path, qa_path: Path) -> tuple[ExtractSummary, dict | None]:
    """The labels of every clip (in manifest order) as shards, the per-clip table, metrics and QA."""
    store, truth = inputs.store, inputs.truth
    summary = ExtractSummary(n_clips=len(clip_ids), n_frames=int(store.manifest.n_frames.sum()))
    names = contract.LABELS_SCHEMA.names
    columns: dict[str, list] = {name: [] for name in names}
    for result in results:
        for name in names:
            columns[name].extend(result.columns[name])
        summary.masked.update(result.counts)
        summary.clips_with_contact += result.contact_frame >= 0
    report = assess_coverage([r.stats for r in results], [r.counts for r in results], config.coverage)
    summary.coverage = report.as_dict(clip_ids)
    summary.n_samples = len(columns["clip_id"])
    summary.n_labels = {name: int(np.sum(columns[f"{name}_mask"])) for name in LABEL_NAMES}

    with atomic.atomic_directory(out_dir) as tmp:
        layout = contract.LabelsLayout(tmp)
        starts = range(0, max(summary.n_samples, 1), config.rows_per_shard)
        for index, start in enumerate(starts):
            stop = start + config.rows_per_shard
            contract.write_table(layout.shard(index), "labels", {n: columns[n][start:stop] for n in names})
        summary.n_shards = len(starts)
        hashes = inputs.store.manifest.set_index("clip_id").content_hash.loc[clip_ids]
        contract.write_table(layout.clip_qa, "clip_qa", _clip_qa_columns(clip_ids, results, report),
                             contract.clips_metadata(clip_ids, hashes))
        contract.write_json(layout.summary, summary.as_dict())
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    contract.write_json(metrics_path, summary.as_dict())

    qa = None
    if truth is not None:
        first = store.manifest.iloc[0]
        frame_hw = (int(first.height), int(first.width))
        labels = pd.DataFrame(columns)
        errors = {clip_id: r.homography_errors_px for clip_id, r in zip(clip_ids, results)}
        stats = dict(zip(clip_ids, (r.stats for r in results)))

        def qa_of(ids: set[str]) -> dict:
            return {**label_qa(labels[labels.clip_id.isin(ids)], truth[truth.clip_id.isin(ids)], frame_hw,
                               config.future_offset, [e for c in ids for e in errors[c]]),
                    "homography_share": pooled_homography_share([stats[c] for c in ids])}

        qa = qa_of(set(clip_ids))
        contract.write_json(qa_path, {"ground_truth": True, **qa, **by_group(truth, qa_of)})
    else:
        contract.write_json(qa_path, {"ground_truth": False, "note": "the clips have no ground truth (not synthetic)"})
    return summary, qa


def _clip_qa_columns(clip_ids: list[str], results: list[ClipLabels], report: CoverageReport) -> dict[str, list]:
    columns = {name: [] for name in contract.CLIP_QA_SCHEMA.names}
    for clip_id, result, degraded, reason in zip(clip_ids, results, report.degraded, report.reasons):
        row = {**result.stats, "clip_id": clip_id, "degraded": degraded, "reason": reason}
        for name in columns:
            columns[name].append(row[name])
    return columns
