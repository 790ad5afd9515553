"""The synthetic source: determinism, shapes, and ground truth checked against independent evidence.

The homography is checked against SIFT matches on the rendered frames, the hand box against the
skin mask, contact points against the boxes and the segmentation, and object motion in plane
coordinates (via the inverse homography) against the clip's contact kind.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from hrp_pipeline.worlds.synthetic import SyntheticClip, SyntheticConfig, generate_clip, iter_clips
from hrp_pipeline.worlds.truth import (
    CONTACT_FIXED,
    CONTACT_NONE,
    CONTACT_PORTABLE,
    SEG_ARM,
    SEG_HAND,
    SEG_OBJECT,
    SEG_TABLE,
)
from hrp_pipeline.vision.skin import skin_mask

BASE = SyntheticConfig(n_clips=2, frames_per_clip=64, frame_size=(128, 128), seed=7, style="procedural")
KIND_CONFIGS = {
    CONTACT_PORTABLE: dataclasses.replace(BASE, p_no_contact=0.0, p_fixed_contact=0.0),
    CONTACT_FIXED: dataclasses.replace(BASE, p_no_contact=0.0, p_fixed_contact=1.0),
    CONTACT_NONE: dataclasses.replace(BASE, p_no_contact=1.0),
}


@pytest.fixture(scope="module")
def clips() -> dict[int, list[SyntheticClip]]:
    """Two default-size clips of each contact kind (about 1.5 s in all)."""
    return {kind: [generate_clip(cfg, i) for i in range(cfg.n_clips)] for kind, cfg in KIND_CONFIGS.items()}


def all_clips(clips: dict[int, list[SyntheticClip]]) -> list[SyntheticClip]:
    return [clip for kind in sorted(clips) for clip in clips[kind]]


def plane_centre_of_box(box: np.ndarray, plane_to_frame: np.ndarray) -> np.ndarray:
    centre = np.array([[(box[0] + box[2]) / 2, (box[1] + box[3]) / 2]], np.float64)
    return cv2.perspectiveTransform(centre[None], np.linalg.inv(plane_to_frame))[0, 0]


# ---------------------------------------------------------------------------------------------
# Config, shapes, determinism


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("n_clips", 0),
        ("frames_per_clip", 1),
        ("frame_size", (16, 128)),
        ("frame_size", (128,)),
        ("p_no_contact", 1.5),
        ("p_fixed_contact", -0.1),
        ("camera_motion", -1.0),
        ("noise_std", float("nan")),
        ("seed", -3),
    ],
)
def test_config_validation_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        SyntheticConfig(**{field: value}, style="procedural")


def test_config_accepts_a_list_frame_size() -> None:
    assert SyntheticConfig(frame_size=[64, 96], style="procedural").frame_size == (64, 96)


def test_shapes_and_dtypes(clips) -> None:
    clip = clips[CONTACT_PORTABLE][1]
    T, (H, W) = BASE.frames_per_clip, BASE.frame_size
    truth = clip.truth
    assert clip.clip_id == "synth-00001"
    assert clip.frames.shape == (T, H, W, 3) and clip.frames.dtype == np.uint8
    assert truth.plane_to_frame.shape == (T, 3, 3) and truth.plane_to_frame.dtype == np.float64
    assert truth.wrist_xy.shape == (T, 2) and truth.wrist_xy.dtype == np.float32
    for box in (truth.hand_box, truth.object_box):
        assert box.shape == (T, 4) and box.dtype == np.float32 and np.isfinite(box).all()
        assert (box[:, 0] <= box[:, 2]).all() and (box[:, 1] <= box[:, 3]).all()
        assert box.min() >= 0 and box[:, [0, 2]].max() <= W - 1 and box[:, [1, 3]].max() <= H - 1
    assert truth.contact_state.shape == (T,) and truth.contact_state.dtype == np.int8
    assert truth.hand_side in (0, 1) and isinstance(truth.hand_side, int)
    assert isinstance(truth.contact_frame, int)
    assert len(truth.contact_points) == T
    assert all(p.dtype == np.float32 and p.ndim == 2 and p.shape[1] == 2 for p in truth.contact_points)
    assert truth.segmentation.shape == (T, H, W) and truth.segmentation.dtype == np.uint8
    # The frames are not flat: a broken renderer that only writes the background would fail.
    assert clip.frames.std() > 15


def test_same_config_and_index_give_the_same_clip() -> None:
    cfg = SyntheticConfig(frames_per_clip=8, frame_size=(64, 64), seed=3, style="procedural")
    a, b = generate_clip(cfg, 2), generate_clip(cfg, 2)
    assert np.array_equal(a.frames, b.frames)
    assert np.array_equal(a.truth.plane_to_frame, b.truth.plane_to_frame)
    assert all(np.array_equal(p, q) for p, q in zip(a.truth.contact_points, b.truth.contact_points))
    other_seed = generate_clip(dataclasses.replace(cfg, seed=4), 2)
    other_index = generate_clip(cfg, 1)
    assert not np.array_equal(a.frames, other_seed.frames)
    assert not np.array_equal(a.frames, other_index.frames)


def test_clip_does_not_depend_on_n_clips() -> None:
    small = SyntheticConfig(n_clips=4, frames_per_clip=6, frame_size=(48, 48), style="procedural")
    big = dataclasses.replace(small, n_clips=8)
    four, eight = list(iter_clips(small)), list(iter_clips(big))
    assert [c.clip_id for c in eight] == [f"synth-{i:05d}" for i in range(8)]
    assert len(four) == 4
    assert np.array_equal(four[3].frames, eight[3].frames)
    assert np.array_equal(four[3].truth.hand_box, eight[3].truth.hand_box)


def test_noise_and_static_camera_leave_the_scene_alone() -> None:
    cfg = SyntheticConfig(frames_per_clip=16, frame_size=(64, 64), seed=1, style="procedural")
    noisy, clean = generate_clip(cfg, 0), generate_clip(dataclasses.replace(cfg, noise_std=0.0), 0)
    assert np.array_equal(noisy.truth.hand_box, clean.truth.hand_box)
    assert np.array_equal(noisy.truth.plane_to_frame, clean.truth.plane_to_frame)
    residual = noisy.frames.astype(float) - clean.frames
    assert 1.5 < residual.std() < 2.5  # noise_std = 2 grey levels
    static = generate_clip(dataclasses.replace(cfg, camera_motion=0.0), 0)
    assert np.allclose(static.truth.plane_to_frame, static.truth.plane_to_frame[0])
    assert not np.allclose(noisy.truth.plane_to_frame, noisy.truth.plane_to_frame[0])


def test_a_shaky_camera_stays_bounded_and_on_the_canvas() -> None:
    """However large camera_motion is, the view stays inside the 2x canvas and the hand in view."""
    cfg = SyntheticConfig(frames_per_clip=48, frame_size=(64, 96), camera_motion=5.0, seed=2, style="procedural")
    H, W = cfg.frame_size
    corners = np.array([[[0, 0], [W - 1, 0], [W - 1, H - 1], [0, H - 1]]], np.float64)
    for index in range(3):
        truth = generate_clip(cfg, index).truth
        for h in truth.plane_to_frame:
            plane = cv2.perspectiveTransform(corners, np.linalg.inv(h))[0]
            assert (plane >= 0).all() and (plane[:, 0] <= 2 * W - 1).all() and (plane[:, 1] <= 2 * H - 1).all()
        steps = np.linalg.norm(np.diff(truth.wrist_xy, axis=0), axis=1)
        assert steps.max() < 0.2 * W  # smooth: no jumps between frames
        assert (truth.wrist_xy >= 0).all() and (truth.wrist_xy[:, 0] <= W - 1).all()


@pytest.mark.parametrize(("frame_size", "frames"), [((48, 80), 12), ((32, 32), 20), ((128, 128), 2)])
def test_other_sizes_and_lengths(frame_size: tuple[int, int], frames: int) -> None:
    cfg = SyntheticConfig(frames_per_clip=frames, frame_size=frame_size, p_no_contact=0.0, style="procedural")
    clip = generate_clip(cfg, 0)
    assert clip.frames.shape == (frames, *frame_size, 3)
    assert clip.truth.contact_state[0] == 0 and clip.truth.contact_state[-1] in (3, 4)


# ---------------------------------------------------------------------------------------------
# Ground truth against independent evidence


@pytest.mark.parametrize("kind", [CONTACT_PORTABLE, CONTACT_FIXED])
@pytest.mark.parametrize(("t1", "t2"), [(10, 20), (5, 35), (30, 60)])
def test_homography_agrees_with_sift(clips, kind: int, t1: int, t2: int) -> None:
    sift = cv2.SIFT_create()
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    for clip in clips[kind]:
        truth = clip.truth
        found = []
        for t in (t1, t2):
            # Table only: hand, forearm and object (and a 3 px margin) masked out.
            table = (truth.segmentation[t] == SEG_TABLE).astype(np.uint8) * 255
            table = cv2.erode(table, np.ones((7, 7), np.uint8))
            grey = cv2.cvtColor(clip.frames[t], cv2.COLOR_RGB2GRAY)
            found.append(sift.detectAndCompute(grey, table))
        (k1, d1), (k2, d2) = found
        pairs = [m for m, n in matcher.knnMatch(d1, d2, k=2) if m.distance < 0.7 * n.distance]
        assert len(pairs) >= 20, f"{clip.clip_id}: only {len(pairs)} SIFT matches"
        p1 = np.float32([k1[m.queryIdx].pt for m in pairs])
        p2 = np.float32([k2[m.trainIdx].pt for m in pairs])
        h_12 = truth.plane_to_frame[t2] @ np.linalg.inv(truth.plane_to_frame[t1])
        predicted = cv2.perspectiveTransform(p1[None].astype(np.float64), h_12)[0]
        error = np.linalg.norm(predicted - p2, axis=1)
        assert np.median(error) < 0.5, f"{clip.clip_id}: median reprojection error {np.median(error):.2f} px"
        # The check has teeth: the camera moved, so "no motion" would be far off.
        assert np.median(np.linalg.norm(p1 - p2, axis=1)) > 2.0


def test_skin_mask_finds_the_hand_and_not_the_table(clips) -> None:
    for clip in all_clips(clips):
        truth = clip.truth
        for t in range(0, BASE.frames_per_clip, 9):
            skin = skin_mask(clip.frames[t])
            x1, y1, x2, y2 = truth.hand_box[t].astype(int)
            in_box = np.zeros_like(skin)
            in_box[y1 : y2 + 1, x1 : x2 + 1] = True
            assert skin[in_box].mean() > 0.4, (clip.clip_id, t)
            # Table pixels away from hand, forearm and object (blended edges excluded).
            scene = cv2.dilate((truth.segmentation[t] != SEG_TABLE).astype(np.uint8), np.ones((5, 5), np.uint8))
            table = (scene == 0) & ~in_box
            assert skin[table].mean() < 0.02, (clip.clip_id, t)
            # And most skin pixels are hand or forearm.
            on_body = np.isin(truth.segmentation[t], (SEG_HAND, SEG_ARM))
            assert (skin & on_body).sum() > 0.9 * skin.sum()


def test_segmentation_matches_the_boxes(clips) -> None:
    for clip in all_clips(clips):
        truth = clip.truth
        for t in (0, 31, 63):
            ys, xs = np.nonzero(truth.segmentation[t] == SEG_HAND)
            assert np.array_equal(truth.hand_box[t], [xs.min(), ys.min(), xs.max(), ys.max()])
            ys, xs = np.nonzero(truth.segmentation[t] == SEG_OBJECT)
            box = truth.object_box[t]  # covers the visible object part (and the part under the hand)
            assert box[0] <= xs.min() and box[1] <= ys.min() and xs.max() <= box[2] and ys.max() <= box[3]


def test_contact_labels_are_consistent(clips) -> None:
    T = BASE.frames_per_clip
    for kind, group in clips.items():
        for clip in group:
            truth = clip.truth
            state = truth.contact_state
            has_points = np.array([len(p) > 0 for p in truth.contact_points])
            assert np.array_equal(has_points, state > 0), clip.clip_id
            if kind == CONTACT_NONE:
                assert truth.contact_frame == -1 and not state.any()
                continue
            j = truth.contact_frame
            # Starts without contact, touches at j and stays in contact, with the clip's kind.
            assert 0.3 * T <= j <= 0.7 * T, j
            assert not state[:j].any() and (state[j:] == kind).all()
            # A touch, not a graze: enough points at first contact to fit a 5-mode GMM.
            assert len(truth.contact_points[j]) >= 5
            for t in range(j, T):
                points = truth.contact_points[t]
                for box in (truth.hand_box[t], truth.object_box[t]):
                    assert (points >= box[:2] - 2.0).all() and (points <= box[2:] + 2.0).all(), (clip.clip_id, t)
                # The points are hand pixels: a wrongly projected point set would miss them.
                x, y = np.round(points).astype(int).T
                assert np.mean(truth.segmentation[t][y, x] == SEG_HAND) > 0.9


@pytest.mark.parametrize("kind", [CONTACT_PORTABLE, CONTACT_FIXED, CONTACT_NONE])
def test_object_moves_only_when_carried(clips, kind: int) -> None:
    for clip in clips[kind]:
        truth = clip.truth
        centres = np.array([plane_centre_of_box(b, h) for b, h in zip(truth.object_box, truth.plane_to_frame)])
        drift = np.linalg.norm(centres - centres[0], axis=1)
        j = truth.contact_frame
        if kind == CONTACT_PORTABLE:
            assert drift[: j + 1].max() < 1.5, clip.clip_id  # lies still until touched
            assert drift[-1] > 10.0, clip.clip_id  # then it is carried away
        else:
            assert drift.max() < 1.5, clip.clip_id  # only the camera moves it in the frame
        # In the frame, the camera moves even a fixed object.
        frame_shift = np.linalg.norm(truth.object_box[:, :2] - truth.object_box[0, :2], axis=1)
        assert frame_shift.max() > 2.0


def test_wrist_is_in_the_frame_and_at_the_hand(clips) -> None:
    H, W = BASE.frame_size
    for clip in all_clips(clips):
        truth = clip.truth
        x, y = truth.wrist_xy.T
        assert (x >= 0).all() and (x <= W - 1).all() and (y >= 0).all() and (y <= H - 1).all()
        box = truth.hand_box
        dx = np.maximum(0, np.maximum(box[:, 0] - x, x - box[:, 2]))
        dy = np.maximum(0, np.maximum(box[:, 1] - y, y - box[:, 3]))
        assert np.hypot(dx, dy).max() <= 3.0, clip.clip_id
        # It lies on the hand or forearm, where they meet.
        xi, yi = np.round(truth.wrist_xy).astype(int).T
        labels = truth.segmentation[np.arange(len(xi)), yi, xi]
        assert np.isin(labels, (SEG_HAND, SEG_ARM)).all()


def test_hand_side_matches_where_the_forearm_enters(clips) -> None:
    W = BASE.frame_size[1]
    for clip in all_clips(clips):
        truth = clip.truth
        arm_bottom = np.nonzero(truth.segmentation[0][-1] == SEG_ARM)[0]  # forearm on the last row
        ys, xs = np.nonzero(truth.segmentation[0] == SEG_ARM)
        side_x = xs[ys == ys.max()].mean() if not len(arm_bottom) else arm_bottom.mean()
        if truth.hand_side == 1:
            assert side_x > W / 2, clip.clip_id  # right hand: from the bottom right
        else:
            assert side_x < W / 2, clip.clip_id


def test_thumb_is_on_the_side_of_the_hand(clips) -> None:
    """Seen from above, a right hand has its thumb left of the wrist-to-fingers direction."""
    for clip in all_clips(clips):
        truth = clip.truth
        for t in (0, 40):
            ys, xs = np.nonzero(truth.segmentation[t] == SEG_HAND)
            pixels = np.stack([xs, ys], 1).astype(float) - truth.wrist_xy[t]
            d = pixels.mean(0) / np.linalg.norm(pixels.mean(0))
            left = pixels @ np.array([d[1], -d[0]])  # image coordinates: y points down
            thumb_side, other_side = (left, -left) if truth.hand_side == 1 else (-left, left)
            assert thumb_side.max() > 1.3 * other_side.max(), (clip.clip_id, t)
