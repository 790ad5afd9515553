"""Run ``extract``: labels for every clip in worker processes, written as Parquet shards."""

from __future__ import annotations

import hashlib
from collections import Counter
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from hrp_pipeline import atomic, contract
from hrp_pipeline.config import result_fields
from hrp_pipeline.data import load_clips, read_detections
from hrp_pipeline.detect.metrics import by_group, with_source
from hrp_pipeline.extract.config import ExtractConfig
from hrp_pipeline.extract.coverage import CoverageReport, assess_coverage, pooled_homography_share
from hrp_pipeline.extract.labels import ClipLabels, clip_labels
from hrp_pipeline.extract.qa import label_qa
from hrp_pipeline.parallel import map_in_workers
from hrp_pipeline.shards import check_partition, fingerprint, read_records, shard_of, write_record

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

    def lines(self) -> list[str]:
        d = self.as_dict()
        return [
            f"extract: {self.n_samples} samples from {self.n_clips} clips ({self.n_frames} frames), "
            f"{self.n_shards} shard(s); {self.clips_with_contact} clips with contact",
            "labels: " + ", ".join(f"{name} {d[f'n_{name}_labels']} ({d[f'{name}_coverage']:.0%})"
                                   for name in LABEL_NAMES),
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


def run_extract(
    config: ExtractConfig,
    clips_dir: Path,
    detections_dir: Path,
    out_dir: Path,
    metrics_path: Path,
    qa_path: Path,
    shard_index: int = 0,
    num_shards: int = 1,
) -> tuple[ExtractSummary, dict | None]:
    """Labels for every clip into ``out_dir`` shards; counts and (synthetic) QA as JSON metrics.

    With ``num_shards`` > 1 this job labels only every ``num_shards``-th clip of the manifest and
    writes its part of ``out_dir`` (labels and a record of each clip's counts and statistics), no
    metrics; :func:`merge_extract` then writes what the single run writes. Returns the summary
    and the QA (None without ground truth, or for a shard).
    """
    inputs = _Inputs.read(clips_dir, detections_dir)
    jobs = [(clip_id, inputs.detections.get(clip_id, inputs.empty), inputs.planes.get(clip_id))
            for clip_id in shard_of(inputs.store.clip_ids, shard_index, num_shards)]
    results = list(map_in_workers(_extract_clip, jobs, config.workers, "extract: labelling clips",
                                  context=_Worker(str(clips_dir), config)))
    clip_ids = [job[0] for job in jobs]
    if num_shards == 1:
        return _write_output(config, inputs, clip_ids, results, Path(out_dir), Path(metrics_path), Path(qa_path))
    layout = contract.LabelsLayout(Path(out_dir))
    layout.root.mkdir(parents=True, exist_ok=True)
    names = contract.LABELS_PART_SCHEMA.names
    contract.write_table(layout.part(shard_index, num_shards), "labels_part",
                         {n: [v for r in results for v in r.columns[n]] for n in names})
    clips = [{"clip_id": clip_id, "n_rows": len(r.columns["clip_id"]), "contact_frame": r.contact_frame,
              "hand_side": r.hand_side, "counts": dict(r.counts), "homography_errors_px": r.homography_errors_px,
              "stats": r.stats} for clip_id, r in zip(clip_ids, results)]
    write_record(layout.root, "extract", shard_index, num_shards, _fingerprint(config, inputs, detections_dir),
                 {"clip_ids": clip_ids, "clips": clips})
    summary = ExtractSummary(n_clips=len(results), n_frames=sum(r.stats["n_frames"] for r in results),
                             n_samples=sum(c["n_rows"] for c in clips),
                             n_labels={name: sum(r.stats[f"{name}_labels"] for r in results) for name in LABEL_NAMES},
                             clips_with_contact=sum(r.contact_frame >= 0 for r in results))
    return summary, None


def merge_extract(
    config: ExtractConfig,
    clips_dir: Path,
    detections_dir: Path,
    out_dir: Path,
    metrics_path: Path,
    qa_path: Path,
    num_shards: int,
) -> tuple[ExtractSummary, dict | None]:
    """The parts of a ``num_shards`` job array in ``out_dir`` as the single run's output and metrics.

    Raises :class:`~hrp_pipeline.shards.ShardError` when a part is missing, duplicated, or from
    other clips, detections or params than this merge's.
    """
    inputs = _Inputs.read(clips_dir, detections_dir)
    layout = contract.LabelsLayout(Path(out_dir))
    records = read_records(layout.root, "extract", num_shards, _fingerprint(config, inputs, detections_dir),
                           "hrp-pipeline extract")
    check_partition([r["clip_ids"] for r in records], inputs.store.clip_ids)
    by_clip: dict[str, ClipLabels] = {}
    for record in records:
        table = contract.read_table(layout.part(record["shard_index"], num_shards), "labels_part").to_pydict()
        start = 0
        for clip in record["clips"]:
            stop = start + clip["n_rows"]
            columns = {name: values[start:stop] for name, values in table.items()}
            by_clip[clip["clip_id"]] = ClipLabels(columns, clip["contact_frame"], clip["hand_side"],
                                                  Counter(clip["counts"]), clip["homography_errors_px"],
                                                  stats=clip["stats"])
            start = stop
    clip_ids = list(inputs.store.clip_ids)
    return _write_output(config, inputs, clip_ids, [by_clip[c] for c in clip_ids], layout.root, Path(metrics_path),
                         Path(qa_path))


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
        by_clip = {clip_id: rows.reset_index(drop=True) for clip_id, rows in detections.groupby("clip_id")}
        truth = with_source(store.ground_truth(), store.manifest) if store.layout.ground_truth.exists() else None
        planes = {}
        if truth is not None:
            for clip_id, rows in truth.groupby("clip_id"):
                planes[clip_id] = np.stack([np.asarray(p, float).reshape(3, 3)
                                            for p in rows.sort_values("frame_index").plane_to_frame])
        return cls(store, by_clip, detections.iloc[0:0], truth, planes)


def _fingerprint(config: ExtractConfig, inputs: _Inputs, detections_dir: Path) -> str:
    detections = [hashlib.sha256(p.read_bytes()).hexdigest()
                  for p in contract.DetectionsLayout(Path(detections_dir)).parts()]
    return fingerprint("extract", result_fields(config, "workers"), list(zip(inputs.store.manifest.clip_id, inputs.store.manifest.content_hash)),
                       detections)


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
        contract.write_table(layout.clip_qa, "clip_qa", _clip_qa_columns(clip_ids, results, report))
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
