"""Clip lists for the video sources: a folder of videos (optionally cut by a CSV) and Ego4D.

Listing is separate from decoding: each function returns the clips to decode plus the ones
already known to be unusable (a bad CSV row, an annotation without times), as rejects.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

from hrp_pipeline.config import ConfigError

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


@dataclass(frozen=True)
class ClipSpec:
    """One clip to decode: ``[start_sec, end_sec)`` of a video (``end_sec=None``: to its end)."""

    clip_id: str
    source: str
    video_path: Path
    start_sec: float = 0.0
    end_sec: float | None = None


@dataclass(frozen=True)
class ListingReject:
    """A clip rejected before decoding (same fields as a ``rejects.parquet`` row)."""

    clip_id: str | None
    source: str
    video_path: Path | None
    start_sec: float | None
    end_sec: float | None
    reason: str
    detail: str


def _resolve(path: str, base: Path) -> Path:
    p = Path(path)
    return p if p.is_absolute() else base / p


def list_video_dir(video_dir: Path, clips_csv: Path | None = None) -> tuple[list[ClipSpec], list[ListingReject]]:
    """Clips of a folder of videos: one per video, or the rows of ``clips_csv``.

    The CSV has a header with columns ``video, start_sec, end_sec`` and optionally ``clip_id``;
    ``video`` is relative to ``video_dir`` (or absolute).
    """
    video_dir = Path(video_dir)
    if not video_dir.is_dir():
        raise ConfigError(f"ingest.video_dir.path: {video_dir} is not a directory")
    if clips_csv is None:
        videos = sorted(
            p for p in video_dir.rglob("*") if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS
        )
        stems = [p.relative_to(video_dir).with_suffix("").as_posix() for p in videos]
        ids = [
            stem if stems.count(stem) == 1 else p.relative_to(video_dir).as_posix()
            for stem, p in zip(stems, videos)
        ]
        return [ClipSpec(clip_id, "video_dir", path) for clip_id, path in zip(ids, videos)], []
    return _list_csv(video_dir, Path(clips_csv))


def _list_csv(video_dir: Path, clips_csv: Path) -> tuple[list[ClipSpec], list[ListingReject]]:
    if not clips_csv.is_file():
        raise ConfigError(f"ingest.video_dir.clips_csv: {clips_csv} does not exist")
    with clips_csv.open(newline="") as f:
        reader = csv.DictReader(f)
        required = {"video", "start_sec", "end_sec"}
        if reader.fieldnames is None or not required <= {c.strip() for c in reader.fieldnames}:
            raise ConfigError(f"{clips_csv} must have a header with columns {sorted(required)} [+ clip_id]")
        rows = [{k.strip(): (v or "").strip() for k, v in row.items() if k is not None} for row in reader]
    specs: list[ClipSpec] = []
    rejects: list[ListingReject] = []
    seen: set[str] = set()
    for line, row in enumerate(rows, start=2):
        path = _resolve(row["video"], video_dir) if row["video"] else None
        try:
            start, end = float(row["start_sec"]), float(row["end_sec"])
        except ValueError:
            rejects.append(
                ListingReject(row.get("clip_id") or None, "video_dir", path, None, None, "bad_annotation",
                              f"{clips_csv}:{line}: start_sec/end_sec are not numbers: {row}")
            )
            continue
        if path is None:
            rejects.append(ListingReject(row.get("clip_id") or None, "video_dir", None, start, end,
                                         "bad_annotation", f"{clips_csv}:{line}: empty video column"))
            continue
        clip_id = row.get("clip_id") or f"{path.stem}_{int(round(start * 1000))}_{int(round(end * 1000))}"
        if clip_id in seen:
            rejects.append(ListingReject(clip_id, "video_dir", path, start, end, "bad_annotation",
                                         f"{clips_csv}:{line}: duplicate clip_id {clip_id!r}"))
            continue
        seen.add(clip_id)
        specs.append(ClipSpec(clip_id, "video_dir", path, start, end))
    return specs, rejects


def list_ego4d(
    root: Path, annotations: Path | None = None, video_subdir: str = "v2/full_scale"
) -> tuple[list[ClipSpec], list[ListingReject], int]:
    """Clips of an Ego4D download: one per narrated action of the FHO annotations.

    Reads ``fho_main.json`` (default ``<root>/v2/annotations/fho_main.json``): ``videos[]`` each
    with ``video_uid`` and ``annotated_intervals[].narrated_actions[]``, whose ``start_sec`` /
    ``end_sec`` (seconds in the full video) bound the clip, as in the paper. Actions flagged
    ``is_rejected`` or not ``is_valid_action`` are filtered out (returned as a count). Videos are
    ``<root>/<video_subdir>/<video_uid>.mp4``.
    """
    root = Path(root)
    annotations = Path(annotations) if annotations else root / "v2" / "annotations" / "fho_main.json"
    if not annotations.is_file():
        raise ConfigError(f"ingest.ego4d.annotations: {annotations} does not exist")
    try:
        data = json.loads(annotations.read_text())
        videos = data["videos"]
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise ConfigError(f"{annotations} is not an Ego4D FHO annotation file (need a 'videos' list): {err}") from err
    specs: list[ClipSpec] = []
    rejects: list[ListingReject] = []
    filtered = 0
    seen: set[str] = set()
    for video in videos:
        video_uid = video.get("video_uid")
        if not video_uid:
            rejects.append(ListingReject(None, "ego4d", None, None, None, "bad_annotation",
                                         f"{annotations}: a video entry has no video_uid"))
            continue
        path = root / video_subdir / f"{video_uid}.mp4"
        actions = [a for interval in video.get("annotated_intervals", []) for a in interval.get("narrated_actions", [])]
        for number, action in enumerate(actions):
            clip_id = action.get("uid") or f"{video_uid}_{number:04d}"
            if action.get("is_rejected") or action.get("is_valid_action") is False:
                filtered += 1
                continue
            start, end = action.get("start_sec"), action.get("end_sec")
            if not isinstance(start, (int, float)) or not isinstance(end, (int, float)):
                rejects.append(ListingReject(clip_id, "ego4d", path, None, None, "bad_annotation",
                                             f"{annotations}: action {clip_id} of {video_uid} has no start_sec/end_sec"))
                continue
            if clip_id in seen:
                rejects.append(ListingReject(clip_id, "ego4d", path, start, end, "bad_annotation",
                                             f"{annotations}: duplicate action uid {clip_id!r}"))
                continue
            seen.add(clip_id)
            specs.append(ClipSpec(clip_id, "ego4d", path, float(start), float(end)))
    return specs, rejects, filtered
