"""Reader API: open any pipeline artifact in one call (for stages and notebooks alike)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd
import zarr

from hrp_pipeline import contract, zarr_stores

#: Zarr decodes this many of a read's one-frame chunks per batch (its default: one at a time). A
#: clip's frames are a run of chunks of one shard; batches of 16 read a 64-frame 128-px clip in
#: about 13 ms instead of 23 (benchmarks/bench_extract.py counts reading in a worker's time).
READ_BATCH = 16


def read_manifest(clips_dir: str | Path = contract.CLIPS_DIR) -> pd.DataFrame:
    """The clip manifest of an ``ingest`` output, one row per clip."""
    return contract.read_table(contract.ClipsLayout(Path(clips_dir)).manifest, "manifest").to_pandas()


def read_rejects(clips_dir: str | Path = contract.CLIPS_DIR) -> pd.DataFrame:
    """The clips ``ingest`` skipped, with ``reason`` and ``detail``."""
    return contract.read_table(contract.ClipsLayout(Path(clips_dir)).rejects, "rejects").to_pandas()


def read_ground_truth(clips_dir: str | Path = contract.CLIPS_DIR) -> pd.DataFrame:
    """Per-frame ground truth of synthetic clips (absent for real video sources)."""
    layout = contract.ClipsLayout(Path(clips_dir))
    if not layout.ground_truth.exists() and layout.manifest.exists():
        raise FileNotFoundError(
            f"{layout.ground_truth} does not exist: only the synthetic source has ground truth."
        )
    return contract.read_table(layout.ground_truth, "ground_truth").to_pandas()


@dataclass
class ClipStore:
    """An ``ingest`` output directory: the manifest plus random access to every clip's frames."""

    root: Path

    @cached_property
    def layout(self) -> contract.ClipsLayout:
        return contract.ClipsLayout(Path(self.root))

    @cached_property
    def manifest(self) -> pd.DataFrame:
        return read_manifest(self.root)

    @cached_property
    def frame_array(self) -> zarr.Array:
        """All frames, N x H x W x 3 uint8 RGB; slice it lazily."""
        return zarr_stores.open_frames(self.layout.frames)

    @cached_property
    def _rows(self) -> dict[str, int]:
        return {clip_id: i for i, clip_id in enumerate(self.manifest["clip_id"])}

    @property
    def clip_ids(self) -> list[str]:
        return list(self.manifest["clip_id"])

    def clip(self, clip_id: str) -> pd.Series:
        """The manifest row of one clip."""
        try:
            return self.manifest.iloc[self._rows[clip_id]]
        except KeyError:
            raise KeyError(f"clip {clip_id!r} is not in {self.layout.manifest}") from None

    def frames(self, clip_id: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Frames ``start:stop`` of a clip, (T, H, W, 3) uint8 RGB."""
        row = self.clip(clip_id)
        n = int(row.n_frames)
        stop = n if stop is None else min(stop, n)
        offset = int(row.frame_offset)
        return self._read(slice(offset + start, offset + stop))

    def frame(self, clip_id: str, index: int) -> np.ndarray:
        """One frame of a clip, (H, W, 3) uint8 RGB."""
        row = self.clip(clip_id)
        if not 0 <= index < int(row.n_frames):
            raise IndexError(f"clip {clip_id!r} has {int(row.n_frames)} frames, asked for frame {index}")
        return self._read(int(row.frame_offset) + index)

    def all_frames(self) -> np.ndarray:
        """Every frame of the store, N x H x W x 3 uint8 RGB, in memory."""
        return self._read(slice(None))

    def _read(self, where) -> np.ndarray:
        try:
            with zarr.config.set({"codec_pipeline.batch_size": READ_BATCH}):
                return self.frame_array[where]
        except (ValueError, RuntimeError, OSError) as err:  # zarr: a shard's checksum, a short file
            raise contract.DamagedStoreError.of(self.layout.frames, err) from err

    def ground_truth(self) -> pd.DataFrame:
        return read_ground_truth(self.root)


def load_clips(clips_dir: str | Path = contract.CLIPS_DIR) -> ClipStore:
    """Open an ``ingest`` output; the manifest and frame store are checked on first use."""
    store = ClipStore(Path(clips_dir))
    store.manifest  # noqa: B018 - fail early, with the contract's message, on a bad directory
    return store


def read_detections(detections_dir: str | Path = contract.DETECTIONS_DIR, clips_dir: str | Path | None = None) -> pd.DataFrame:
    """The detections table (all parts), in manifest order when ``clips_dir`` is given."""
    layout = contract.DetectionsLayout(Path(detections_dir))
    parts = layout.parts()
    if not parts:
        raise FileNotFoundError(f"no detections*.parquet in {layout.root} (has `detect` run? try `dvc repro`)")
    df = pd.concat([contract.read_table(p, "detections").to_pandas() for p in parts], ignore_index=True)
    if clips_dir is not None:
        order = {clip_id: i for i, clip_id in enumerate(load_clips(clips_dir).manifest.clip_id)}
        df = df.assign(_order=df.clip_id.map(order)).sort_values(["_order", "frame_index", "hand_side"], kind="stable")
        df = df.drop(columns="_order").reset_index(drop=True)
    return df


def check_made_from(paths: list[Path], store: ClipStore, what: str, stage: str) -> None:
    """Raise :class:`contract.MismatchedInputsError` unless the tables at ``paths`` (together) were
    made from exactly the clips of ``store``, frame for frame (the content hashes they record,
    :func:`contract.clips_metadata`). Tables that record no clips (older runs) are not checked."""
    here = dict(zip(store.manifest.clip_id, store.manifest.content_hash))
    fix = f"{what} and {store.root} come from different runs; re-run {stage} on these clips (`dvc repro {stage}`)"
    seen: set[str] = set()
    for path in paths:
        recorded = contract.recorded_clips(path)
        if recorded is None:
            return
        for clip_id, digest in recorded.items():
            if clip_id not in here:
                raise contract.MismatchedInputsError(f"{path} was made from clip {clip_id!r}, which {store.root} "
                                                     f"does not hold: {fix}")
            if here[clip_id] != digest:
                raise contract.MismatchedInputsError(
                    f"{path} was made from other frames of clip {clip_id!r} than {store.root} holds (content hash "
                    f"{digest[:12]} there, {here[clip_id][:12]} here): {fix}")
        seen.update(recorded)
    if paths and (missing := [c for c in here if c not in seen]):
        raise contract.MismatchedInputsError(f"{what} holds nothing of clip {missing[0]!r} of {store.root} "
                                             f"({len(missing)} clip(s) missing): {fix}")


def read_clip_qa(labels_dir: str | Path = contract.LABELS_DIR) -> pd.DataFrame:
    """The per-clip quality table of an extract output (one row per clip)."""
    return contract.read_table(contract.LabelsLayout(Path(labels_dir)).clip_qa, "clip_qa").to_pandas()


def read_labels(labels_dir: str | Path = contract.LABELS_DIR) -> pd.DataFrame:
    """Every label shard as one DataFrame (one row per sample)."""
    layout = contract.LabelsLayout(Path(labels_dir))
    shards = layout.shards()
    if not shards:
        raise FileNotFoundError(f"no shard-*.parquet in {layout.root} (has `extract` run? try `dvc repro`)")
    return pd.concat([contract.read_table(p, "labels").to_pandas() for p in shards], ignore_index=True)
