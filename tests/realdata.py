"""Small real-format inputs for the real-data path: an Ego4D download, 100DOH arrays, an MAE file.

``write_real_data(folder)`` writes, under ``folder``:

- ``ego4d/``: an Ego4D-layout download. ``v2/full_scale/<video_uid>.mp4`` are real mp4v videos
  (cv2.VideoWriter, 20 fps, 160 x 120) whose frames are clips of the synthetic generator
  (:mod:`hrp_pipeline.worlds.synthetic`: a hand touching an object on a textured table, moving
  camera), so SIFT homographies work and labels come out; one video is two generated clips back
  to back, as a long video holds several actions. ``v2/annotations/fho_main.json`` has the FHO
  layout (``videos[].annotated_intervals[].narrated_actions[]`` with the fields of the real
  file) and lists: valid actions (one without a ``uid``, whose clip id is then
  ``<video_uid>_<position>``), an ``is_rejected`` one, an ``is_valid_action: false`` one, one too
  short for the label horizon, one without ``end_sec`` and one of a video that is not there.
- ``doh/``: the 100DOH detector's outputs in the ``doh_arrays`` layout, one ``<clip_id>.npz``
  per ingested clip (``hand_dets_<t>`` / ``obj_dets_<t>`` for ingested frame ``t`` of the
  clip), made from the generator's ground truth, in pixels of the *video* (``image_size`` =
  120 x 160; the pipeline scales them to the ingested 96 x 128). Each frame also holds a hand
  and an object below the thresholds and a distractor object away from the hand's offset
  target; frame 0 has no keys and frame 1 empty arrays. One clip has a ``.wrist.npz`` (joint 0
  = the true wrist; frame 2 as OpenPose writes a joint it did not find). The rejected action
  has an npz too (a user runs the detector on every action): an orphan the stage warns about.
- ``mae_pretrain_vit_random.pth``: ``{"model": state_dict}`` with MAE's key names (timm's, plus
  the decoder and mask token of a pre-training checkpoint) for a random width-128, depth-2
  ViT/16 at 224 px (the release's grid; the pipeline interpolates it to 64 px).
- ``expected.json``: the answer key the test checks against (below).

It returns the params overrides (nested, absolute paths) that point ``params.yaml`` at these.

How ingested frames map to the arrays' indices: ``ingest`` samples ``[start_sec, end_sec)`` at
``ingest.fps`` taking, for each time ``start + k / fps``, the first video frame whose timestamp
``i / video_fps`` reaches it, starting at video frame ``round(start * video_fps)``
(:func:`hrp_pipeline.ingest.video.decode_interval`); the ``k``-th kept frame is ingested frame
``k`` of the clip and ``hand_dets_<k>`` its detections. :func:`sampled_video_frames` is that rule.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch

from hrp_pipeline.worlds.synthetic import SyntheticConfig, generate_clip
from tests.encoders.test_vit import random_timm_state

VIDEO_HW = (120, 160)  # (height, width) of the videos, and of the images the "detector" saw
FRAME_HW = (96, 128)  # ingest.frame_size: frames are resized by 0.8
VIDEO_FPS = 20.0
INGEST_FPS = 10.0  # every other video frame
FUTURE_OFFSET = 10  # label horizon (frames at INGEST_FPS)
SYNTH_FRAMES = 96  # generated frames per synthetic clip (4.8 s of video)
SYNTH = SyntheticConfig(frames_per_clip=SYNTH_FRAMES, frame_size=VIDEO_HW, seed=2, p_no_contact=0.0, style="procedural")

HAND_THRESHOLD = OBJECT_THRESHOLD = 0.5
HAND_SCORE, OBJECT_SCORE = 0.95, 0.9  # the true hand and object
LOW_SCORE = 0.3  # a second hand, and a copy of the active object, below the thresholds
DISTRACTOR_SCORE = 0.8  # an object above the threshold, far from the hand's offset target

#: The checkpoint: a random ViT/16 of width 128 (2 heads: width / 64), depth 2, at 224 px.
CKPT_DIM, CKPT_DEPTH, CKPT_PATCH, CKPT_IMAGE = 128, 2, 16, 224
ENCODER_IMAGE_SIZE = 64  # encoder.image_size: the position table is interpolated to a 4 x 4 grid
CHECKPOINT_NAME = "mae_pretrain_vit_random.pth"
EXPECTED_NAME = "expected.json"

VIDEO_A = "4a6b3c1e-9f0d-4e2a-8c57-1b2d3e4f5a60"  # synthetic clips 0 and 1, back to back
VIDEO_B = "7d8e9f0a-1b2c-4d3e-9f4a-5b6c7d8e9f01"  # synthetic clip 2
VIDEO_MISSING = "e0f1a2b3-c4d5-4e6f-8a7b-9c0d1e2f3a4b"  # annotated, but not downloaded
VIDEO_CLIPS = {VIDEO_A: (0, 1), VIDEO_B: (2,)}
WRIST_CLIP = "b1c2d3e4-0000-4000-8000-00000000b000"  # the clip with a .wrist.npz


def _action(uid: str | None, start: float | None, end: float | None, text: str, *, rejected: bool = False,
            valid: bool = True, interval_start: float = 0.0) -> dict:
    """A narrated action with the fields of Ego4D's fho_main.json (frames at 30 fps, as Ego4D)."""
    frame = lambda sec: None if sec is None else int(round(sec * 30))  # noqa: E731
    rel = lambda sec: None if sec is None else sec - interval_start  # noqa: E731
    middle = None if start is None or end is None else (start + end) / 2
    action = {
        "warnings": [], "start_sec": start, "end_sec": end, "start_frame": frame(start), "end_frame": frame(end),
        "is_valid_action": valid, "is_partial": False,
        "clip_start_sec": rel(start), "clip_end_sec": rel(end),
        "clip_start_frame": frame(rel(start)), "clip_end_frame": frame(rel(end)),
        "narration_timestamp_sec": middle, "clip_narration_timestamp_sec": rel(middle),
        "narration_text": text, "narration_annotation_uid": f"narration-{text[:8]}",
        "structured_verb": "take_(pick,_grab,_get)", "freeform_verb": "pick",
        "state_transition": "", "critical_frames": None, "clip_critical_frames": None, "frames": None,
        "is_rejected": rejected, "is_invalid_annotation": False,
        "reject_reason": "bad_narration" if rejected else None, "stage": 3,
    }
    if uid is not None:
        action["uid"] = uid
    return action


def _interval(clip_uid: str, start: float, end: float, actions: list[dict]) -> dict:
    return {"clip_uid": clip_uid, "start_sec": start, "end_sec": end, "narrated_actions": actions}


def annotations() -> dict:
    """fho_main.json. Video A: 2 intervals, 3 actions (valid, rejected, valid without uid: its
    clip id is ``<video_uid>_0002``, the position counting the rejected one). Video B: valid,
    invalid, too short (8 frames <= future_offset), no end_sec. Video C: a valid action, no file."""
    return {
        "version": "v2", "date": "230105", "description": "test: Ego4D FHO layout, synthetic videos",
        "manifest": "s3://ego4d-consortium-sharing/public/v2/full_scale/manifest.csv",
        "videos": [
            {"video_uid": VIDEO_A, "annotated_intervals": [
                _interval("a-clip-0", 0.0, 6.0, [
                    _action("a0000000-0000-4000-8000-00000000a000", 0.55, 4.55, "#C C picks the box"),
                    _action("a0000000-0000-4000-8000-00000000a001", 2.0, 6.0, "#C C looks around",
                            rejected=True)]),
                _interval("a-clip-1", 4.8, 9.6, [
                    _action(None, 5.0, 9.0, "#C C touches the box", interval_start=4.8)]),
            ]},
            {"video_uid": VIDEO_B, "annotated_intervals": [
                _interval("b-clip-0", 0.0, 4.8, [
                    _action(WRIST_CLIP, 0.3, 4.4, "#C C holds the box"),
                    _action("b1c2d3e4-0000-4000-8000-00000000b001", 1.0, 3.0, "#O man X walks",
                            valid=False),
                    _action("b1c2d3e4-0000-4000-8000-00000000b002", 1.0, 1.8, "#C C moves the hand"),
                    _action("b1c2d3e4-0000-4000-8000-00000000b003", 2.0, None, "#C C waits"),
                ]),
            ]},
            {"video_uid": VIDEO_MISSING, "annotated_intervals": [
                _interval("c-clip-0", 0.0, 5.0, [
                    _action("c0000000-0000-4000-8000-00000000c000", 0.0, 4.0, "#C C opens a drawer")]),
            ]},
        ],
    }


def sampled_video_frames(start: float, end: float, video_fps: float, fps: float, n_video_frames: int) -> list[int]:
    """Video frame indices of the ingested frames of ``[start, end)`` (see the module docstring)."""
    kept = []
    target = start
    for index in range(int(round(start * video_fps)), n_video_frames):
        timestamp = index / video_fps
        if timestamp >= end - 1e-9:
            break
        if timestamp + 1e-9 < target:
            continue
        kept.append(index)
        while target <= timestamp + 1e-9:
            target += 1.0 / fps
    return kept


def _write_video(path: Path, frames_rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    height, width = frames_rgb.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), VIDEO_FPS, (width, height))
    assert writer.isOpened(), f"cannot write {path}"
    for frame in frames_rgb:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()


def _edges(box: np.ndarray) -> np.ndarray:
    """A ground-truth box (bounds of covered pixel centres) as a box spanning those pixels."""
    x1, y1, x2, y2 = (float(v) for v in box)
    return np.array([x1, y1, x2 + 1.0, y2 + 1.0])


def _distractor(object_box: np.ndarray) -> np.ndarray:
    """A 12 x 12 box in the image corner farthest from the object's centre."""
    height, width = VIDEO_HW
    cx, cy = (object_box[0] + object_box[2]) / 2, (object_box[1] + object_box[3]) / 2
    x = 2.0 if cx > width / 2 else width - 14.0
    y = 2.0 if cy > height / 2 else height - 14.0
    return np.array([x, y, x + 12.0, y + 12.0])


def _frame_rows(hand: np.ndarray, obj: np.ndarray, state: int, side: int) -> tuple[np.ndarray, np.ndarray]:
    """100DOH ``hand_dets`` and ``obj_dets`` of one frame (video pixels)."""
    centre = lambda b: np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2])  # noqa: E731
    vector = centre(obj) - centre(hand)
    length = float(np.hypot(*vector))
    direction = vector / length if length > 0 else np.array([1.0, 0.0])
    true_hand = [*hand, HAND_SCORE, state, length / 10000.0, *direction, side]
    # Another hand, of the other side and "in contact", but below the threshold.
    low_hand = [4.0, 4.0, 30.0, 30.0, LOW_SCORE, 3, 0.001, 1.0, 0.0, 1 - side]
    objects = [
        [*obj, LOW_SCORE, 0, 0, 0, 0, 0],  # first, and exactly at the target: wins unless thresholded first
        [*_distractor(obj), DISTRACTOR_SCORE, 0, 0, 0, 0, 0],
        [*obj, OBJECT_SCORE, 0, 0, 0, 0, 0],
    ]
    return np.array([true_hand, low_hand], np.float32), np.array(objects, np.float32)


def _scaled(values, factor: float) -> list[float]:
    return [float(v) * factor for v in values]


def _write_checkpoint(path: Path) -> None:
    state = random_timm_state(dim=CKPT_DIM, depth=CKPT_DEPTH, patch=CKPT_PATCH, image=CKPT_IMAGE, seed=3)
    g = torch.Generator().manual_seed(4)
    dec, n = 64, (CKPT_IMAGE // CKPT_PATCH) ** 2 + 1
    state.update({  # what an MAE pre-training checkpoint holds beside the encoder
        "mask_token": torch.zeros(1, 1, dec),
        "decoder_embed.weight": torch.randn(dec, CKPT_DIM, generator=g) * 0.02,
        "decoder_embed.bias": torch.zeros(dec),
        "decoder_pos_embed": torch.randn(1, n, dec, generator=g),
        "decoder_norm.weight": torch.ones(dec), "decoder_norm.bias": torch.zeros(dec),
        "decoder_pred.weight": torch.randn(3 * CKPT_PATCH**2, dec, generator=g) * 0.02,
        "decoder_pred.bias": torch.zeros(3 * CKPT_PATCH**2),
    })
    for name, shape in (("norm1.weight", (dec,)), ("attn.qkv.weight", (3 * dec, dec)), ("attn.qkv.bias", (3 * dec,)),
                        ("attn.proj.weight", (dec, dec)), ("mlp.fc1.weight", (4 * dec, dec)),
                        ("mlp.fc2.weight", (dec, 4 * dec)), ("norm2.weight", (dec,))):
        state[f"decoder_blocks.0.{name}"] = torch.randn(*shape, generator=g) * 0.02
    torch.save({"model": state}, path)


def write_real_data(folder: Path) -> dict:
    """Write the inputs under ``folder`` (see the module docstring); return the params overrides."""
    folder = Path(folder).resolve()
    root, doh = folder / "ego4d", folder / "doh"
    fho = annotations()
    (root / "v2" / "annotations").mkdir(parents=True, exist_ok=True)
    (root / "v2" / "annotations" / "fho_main.json").write_text(json.dumps(fho, indent=1))
    doh.mkdir(parents=True, exist_ok=True)
    scale = FRAME_HW[1] / VIDEO_HW[1]
    assert scale == FRAME_HW[0] / VIDEO_HW[0]

    expected = {"clips": {}, "rejects": {}, "filtered": 0, "orphans": [], "skipped": {},
                "frame_hw": list(FRAME_HW), "video_hw": list(VIDEO_HW)}
    skipped = {"hand_below_threshold": 0, "object_below_threshold": 0, "wrist_invalid": 0}
    for video in fho["videos"]:
        uid = video["video_uid"]
        path = root / "v2" / "full_scale" / f"{uid}.mp4"
        clips = [generate_clip(SYNTH, index) for index in VIDEO_CLIPS.get(uid, ())]
        if clips:
            _write_video(path, np.concatenate([c.frames for c in clips]))
        n_video = SYNTH_FRAMES * len(clips)
        actions = [a for interval in video["annotated_intervals"] for a in interval["narrated_actions"]]
        for number, action in enumerate(actions):
            clip_id = action.get("uid") or f"{uid}_{number:04d}"
            start, end = action["start_sec"], action["end_sec"]
            if action["is_rejected"] or not action["is_valid_action"]:
                expected["filtered"] += 1
                if not action["is_rejected"]:
                    continue
                # The detector was run on this action too: its file matches no ingested clip.
                expected["orphans"].append(f"{clip_id}.npz")
                np.savez(doh / f"{clip_id}.npz", image_size=np.array(VIDEO_HW), hand_dets_0=np.zeros((0, 10)))
                continue
            if end is None:
                expected["rejects"][clip_id] = "bad_annotation"
                continue
            if not clips:
                expected["rejects"][clip_id] = "missing_file"
                continue
            frames = sampled_video_frames(start, end, VIDEO_FPS, INGEST_FPS, n_video)
            if len(frames) <= FUTURE_OFFSET:
                expected["rejects"][clip_id] = "too_short"
                continue
            segment = {frames[0] // SYNTH_FRAMES}
            assert segment == {f // SYNTH_FRAMES for f in frames}, f"action {clip_id} spans two scenes"
            truth = clips[segment.pop()].truth
            local = [f % SYNTH_FRAMES for f in frames]
            state = truth.contact_state[local].astype(int)
            side = int(truth.hand_side)
            contact = np.flatnonzero(state)
            assert 3 <= contact[0] <= len(frames) - 5 and (state[contact[0]:] > 0).all(), (clip_id, state)
            arrays = {"image_size": np.array(VIDEO_HW)}
            wrists, rows = {}, []
            for t, s in enumerate(local):
                if t == 0:
                    continue  # no keys: no detections in frame 0
                if t == 1:
                    arrays["hand_dets_1"] = arrays["obj_dets_1"] = np.zeros((0, 10))
                    continue
                hand, obj = _edges(truth.hand_box[s]), _edges(truth.object_box[s])
                arrays[f"hand_dets_{t}"], arrays[f"obj_dets_{t}"] = _frame_rows(hand, obj, int(state[t]), side)
                skipped["hand_below_threshold"] += 1
                skipped["object_below_threshold"] += 1
                wrist = None
                if clip_id == WRIST_CLIP:
                    joints = np.tile([*truth.wrist_xy[s], 0.9], (21, 1)).astype(np.float32)
                    if t == 2:
                        joints[:] = 0.0  # OpenPose's "not found": ignored
                        skipped["wrist_invalid"] += 1
                    else:
                        wrist = _scaled(truth.wrist_xy[s], scale)
                    wrists[f"{'right' if side else 'left'}_{t}"] = joints
                box = _scaled(hand, scale)
                rows.append({
                    "frame_index": t, "hand_side": side, "hand_box": box, "hand_score": HAND_SCORE,
                    "contact_state": int(state[t]), "has_object": bool(state[t] > 0),
                    "object_box": _scaled(obj, scale) if state[t] > 0 else [0.0] * 4,
                    "object_score": OBJECT_SCORE if state[t] > 0 else 0.0,
                    "wrist_xy": wrist or [(box[0] + box[2]) / 2, (box[1] + box[3]) / 2],
                    "wrist_from_detector": wrist is not None,
                })
            np.savez(doh / f"{clip_id}.npz", **arrays)
            if wrists:
                np.savez(doh / f"{clip_id}.wrist.npz", **wrists)
            expected["clips"][clip_id] = {
                "video": str(path), "start_sec": start, "end_sec": end, "n_frames": len(frames),
                "video_frames": frames, "contact_frame": int(contact[0]), "hand_side": side,
                "plane_to_frame": [truth.plane_to_frame[s].reshape(9).tolist() for s in local],
                "detections": rows,
            }
    expected["skipped"] = skipped
    checkpoint = folder / CHECKPOINT_NAME
    _write_checkpoint(checkpoint)
    (folder / EXPECTED_NAME).write_text(json.dumps(expected))
    return {
        "future_offset": FUTURE_OFFSET,
        "ingest": {"source": "ego4d", "fps": INGEST_FPS, "frame_size": list(FRAME_HW),
                   "ego4d": {"root": str(root), "annotations": "", "video_subdir": "v2/full_scale"}},
        "detect": {"detector": "doh_arrays", "workers": 1,
                   "doh_arrays": {"path": str(doh), "hand_threshold": HAND_THRESHOLD,
                                  "object_threshold": OBJECT_THRESHOLD}},
        "extract": {"workers": 1},
        "encoder": {"init": "checkpoint", "checkpoint": str(checkpoint), "format": "mae",
                    "image_size": ENCODER_IMAGE_SIZE},
        "pretrain": {"steps": 4, "batch_size": 8, "checkpoint_every": 2, "log_every": 1},
    }


def load_expected(folder: Path) -> dict:
    """The answer key :func:`write_real_data` wrote."""
    return json.loads((Path(folder) / EXPECTED_NAME).read_text())
