"""Pictures for people: contact sheets of ingested clips with their ground truth drawn."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from hrp_pipeline.data import load_clips

# RGB colours.
HAND = (40, 220, 60)
OBJECT = (60, 140, 255)
WRIST = (255, 40, 40)
CONTACT = (255, 230, 0)
DETECTED_HAND = (255, 0, 255)
DETECTED_OBJECT = (0, 255, 255)
TEXT = (255, 255, 255)
CONTACT_NAMES = {0: "none", 1: "self", 2: "other", 3: "portable", 4: "fixed"}


def _box(image: np.ndarray, box, colour, scale: int) -> None:
    x1, y1, x2, y2 = (int(round(v * scale)) for v in box)
    cv2.rectangle(image, (x1, y1), (x2, y2), colour, 1)


def _label(image: np.ndarray, text: str, y: int) -> None:
    cv2.putText(image, text, (3, y), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 2, cv2.LINE_AA)
    cv2.putText(image, text, (3, y), cv2.FONT_HERSHEY_SIMPLEX, 0.35, TEXT, 1, cv2.LINE_AA)


def draw_truth(frame: np.ndarray, truth: pd.Series | None, scale: int, caption: str) -> np.ndarray:
    """The frame upscaled by ``scale`` with the hand box, object box, wrist and contact points."""
    image = cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    image = np.ascontiguousarray(image)
    if truth is not None:
        _box(image, truth.object_box, OBJECT, scale)
        _box(image, truth.hand_box, HAND, scale)
        for x, y in truth.contact_points:
            cv2.circle(image, (int(round(x * scale)), int(round(y * scale))), 1, CONTACT, -1)
        wx, wy = truth.wrist_xy
        cv2.circle(image, (int(round(wx * scale)), int(round(wy * scale))), 3, WRIST, -1)
        caption = f"{caption} {CONTACT_NAMES.get(int(truth.contact_state), '?')}"
    _label(image, caption, 12)
    return image


def draw_detections(image: np.ndarray, rows: pd.DataFrame, scale: int) -> None:
    """Detected hands (magenta, wrist as a cross) and their active objects (cyan), in place."""
    for row in rows.itertuples():
        _box(image, row.hand_box, DETECTED_HAND, scale)
        if row.has_object:
            _box(image, row.object_box, DETECTED_OBJECT, scale)
        wx, wy = (int(round(v * scale)) for v in row.wrist_xy)
        cv2.drawMarker(image, (wx, wy), DETECTED_HAND, cv2.MARKER_CROSS, 7, 1)


def contact_sheet(
    clips_dir: str | Path,
    n_clips: int = 4,
    frames_per_clip: int = 6,
    scale: int = 2,
    detections_dir: str | Path | None = None,
) -> np.ndarray:
    """An RGB image: one row per clip (evenly spread over the manifest), frames evenly spaced.

    Ground truth is drawn where the clips have it; detections too when ``detections_dir`` is given.
    """
    from hrp_pipeline.data import read_detections  # the detect stage is optional here

    store = load_clips(clips_dir)
    detections = None
    if detections_dir is not None:
        detections = read_detections(detections_dir).groupby(["clip_id", "frame_index"])
    truth = None
    if store.layout.ground_truth.exists():
        truth = store.ground_truth().set_index(["clip_id", "frame_index"]).sort_index()
    manifest = store.manifest
    picks = np.unique(np.linspace(0, len(manifest) - 1, min(n_clips, len(manifest))).round().astype(int))
    rows = []
    for i in picks:
        clip = manifest.iloc[i]
        n = int(clip.n_frames)
        indices = np.unique(np.linspace(0, n - 1, min(frames_per_clip, n)).round().astype(int))
        tiles = []
        for t in indices:
            row_truth = None if truth is None else truth.loc[(clip.clip_id, int(t))]
            tile = draw_truth(store.frame(clip.clip_id, int(t)), row_truth, scale, f"{clip.clip_id} t={t}")
            if detections is not None and (clip.clip_id, int(t)) in detections.groups:
                draw_detections(tile, detections.get_group((clip.clip_id, int(t))), scale)
            tiles.append(tile)
        while len(tiles) < frames_per_clip:
            tiles.append(np.zeros_like(tiles[0]))
        rows.append(np.concatenate([np.pad(t, ((1, 1), (1, 1), (0, 0))) for t in tiles], axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    sheet = np.concatenate(rows, axis=0)
    legend = np.zeros((18, sheet.shape[1], 3), np.uint8)
    entries = []
    if truth is not None:
        entries += [("hand box", HAND), ("object box", OBJECT), ("wrist", WRIST), ("contact points", CONTACT)]
    if detections is not None:
        entries += [("detected hand + wrist", DETECTED_HAND), ("detected object", DETECTED_OBJECT)]
    x = 4
    for name, colour in entries:
        cv2.putText(legend, name, (x, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
        x += 10 + 8 * len(name)
    return np.concatenate([legend, sheet], axis=0)


def write_contact_sheet(clips_dir: str | Path, out: str | Path, **kwargs) -> Path:
    return write_png(contact_sheet(clips_dir, **kwargs), out)


def label_sheet(labels_dir: str | Path, clips_dir: str | Path, n: int = 12, columns: int = 4, scale: int = 2) -> np.ndarray:
    """A grid of sample frames with their labels drawn (the paper's Fig. 3, for checking by eye).

    Contact: the GMM means (yellow discs); hand: the future wrist (red disc, with a line from the
    current wrist when the hand is visible); object: the projected active-object box (blue).
    Samples with all three labels come first, spread over the clips.
    """
    from hrp_pipeline.data import read_labels

    store = load_clips(clips_dir)
    labels = read_labels(labels_dir)
    full = labels.contact_mask & labels.hand_mask & labels.object_mask
    ranked = labels.assign(_full=full, _rank=labels.groupby("clip_id").cumcount())
    ranked = pd.concat([ranked[ranked._full], ranked[~ranked._full]])
    picks = ranked.groupby("clip_id", sort=False).head(max(1, n // max(1, labels.clip_id.nunique()) + 1))
    picks = picks.head(n)
    tiles = [_label_tile(store.frame(row.clip_id, int(row.frame_index)), row, scale, f"{row.clip_id} t={row.frame_index}")
             for row in picks.itertuples()]
    return _with_legend(_grid(tiles, columns))


def worst_clips_sheet(labels_dir: str | Path, clips_dir: str | Path, worst: int = 4, columns: int = 4,
                      scale: int = 2) -> np.ndarray:
    """One row per clip, the ``worst`` clips first: lowest homography share, then hand coverage.

    Each row shows ``columns`` frames spread over the clip with whatever labels they got (none
    where every label was masked); the first tile is captioned with the clip's homography share,
    hand coverage and, for degraded clips, the reason ``extract`` recorded.
    """
    from hrp_pipeline.data import read_clip_qa, read_labels

    store = load_clips(clips_dir)
    labels = read_labels(labels_dir)
    by_frame = {(r.clip_id, int(r.frame_index)): r for r in labels.itertuples()}
    clips = read_clip_qa(labels_dir).sort_values(["homography_share", "hand_coverage"], na_position="first")
    tiles = []
    for clip in clips.head(worst).itertuples():
        n = int(clip.n_frames)
        for k, t in enumerate(np.linspace(0, n - 1, columns).round().astype(int)):
            cover = "n/a" if clip.hand_coverage is None or np.isnan(clip.hand_coverage) else f"{clip.hand_coverage:.0%}"
            caption = f"{clip.clip_id} H {clip.homography_share:.0%} hand {cover}" if k == 0 else f"t={t}"
            tile = _label_tile(store.frame(clip.clip_id, int(t)), by_frame.get((clip.clip_id, int(t))), scale, caption)
            if k == 1 and clip.degraded:
                _label(tile, str(clip.reason)[:40], tile.shape[0] - 6)
            tiles.append(tile)
    return _with_legend(_grid(tiles, columns))


def _label_tile(frame: np.ndarray, row, scale: int, caption: str) -> np.ndarray:
    """One frame, upscaled, with the labels of its row (None: no labels) and a caption."""
    h, w = frame.shape[:2]
    image = np.ascontiguousarray(cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST))
    sx, sy = w * scale, h * scale
    if row is not None:
        if row.object_mask:
            x1, y1, x2, y2 = row.object
            cv2.rectangle(image, (int(x1 * sx), int(y1 * sy)), (int(x2 * sx), int(y2 * sy)), OBJECT, 2)
        if row.contact_mask:
            for x, y in np.asarray(row.contact).reshape(-1, 2):
                cv2.circle(image, (int(x * sx), int(y * sy)), 4, CONTACT, -1)
                cv2.circle(image, (int(x * sx), int(y * sy)), 4, (0, 0, 0), 1)
        if row.hand_mask:
            x, y = row.hand
            cv2.circle(image, (int(x * sx), int(y * sy)), 5, WRIST, -1)
            cv2.circle(image, (int(x * sx), int(y * sy)), 5, (0, 0, 0), 1)
    _label(image, caption, 12)
    return np.pad(image, ((1, 1), (1, 1), (0, 0)))


def _grid(tiles: list[np.ndarray], columns: int) -> np.ndarray:
    tiles = list(tiles)
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i : i + columns], axis=1) for i in range(0, len(tiles), columns)]
    return np.concatenate(rows, axis=0)


def _with_legend(sheet: np.ndarray) -> np.ndarray:
    legend = np.zeros((18, sheet.shape[1], 3), np.uint8)
    x = 4
    for name, colour in (("contact (5 GMM means)", CONTACT), ("future wrist", WRIST), ("active object", OBJECT)):
        cv2.putText(legend, name, (x, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
        x += 10 + 8 * len(name)
    return np.concatenate([legend, sheet], axis=0)


def write_png(image: np.ndarray, out: str | Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {out}")
    return out
