"""The realistic synthetic world: photo tables, skin bands, lighting, codec; truth against evidence."""

from __future__ import annotations

import math
from collections import Counter

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import skimage.data
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hrp_pipeline import contract
from hrp_pipeline.worlds import looks, photos, realism
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.ingest.pipeline import run_ingest
from hrp_pipeline.worlds.synthetic import SyntheticConfig, generate_clip
from hrp_pipeline.worlds.truth import SEG_HAND, SEG_OBJECT, SEG_TABLE

REAL = SyntheticConfig(n_clips=3, frames_per_clip=40, frame_size=(128, 128), seed=5)


@pytest.fixture(scope="module")
def clips():
    return [generate_clip(REAL, i) for i in range(3)]


@pytest.fixture(scope="module")
def many():
    """24 short clips: enough to see every band and several kinds."""
    cfg = SyntheticConfig(frames_per_clip=12, frame_size=(64, 64), seed=11, codec="none")
    return [generate_clip(cfg, i) for i in range(24)]


def _box(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.min(), ys.min(), xs.max(), ys.max()], np.float32)


def _apply(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = np.c_[pts, np.ones(len(pts))] @ h.T
    return q[:, :2] / q[:, 2:]


def test_realistic_is_the_default_and_deterministic(clips):
    assert SyntheticConfig().style == "realistic"
    again = generate_clip(REAL, 1)
    assert np.array_equal(again.frames, clips[1].frames)
    for name in ("plane_to_frame", "wrist_xy", "hand_box", "object_box", "contact_state", "skin_rgb", "segmentation"):
        assert np.array_equal(getattr(again.truth, name), getattr(clips[1].truth, name)), name
    assert (again.truth.background, again.truth.skin_band) == (clips[1].truth.background, clips[1].truth.skin_band)


@pytest.mark.parametrize("field, value", [("style", "photo"), ("codec", "h265"), ("codec_quality", 0),
                                          ("codec_quality", 101), ("lighting", -1.0), ("motion_blur", math.nan),
                                          ("backgrounds", 3)])
def test_new_params_are_validated_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        SyntheticConfig(**{field: value})


def test_sift_homography_on_photo_tables_matches_the_truth(clips):
    """Independent evidence: SIFT + RANSAC on the table pixels of two frames vs plane_to_frame."""
    sift = cv2.SIFT_create()
    checked = 0
    for clip in clips:
        t1, t2 = 0, 10
        found = []
        for t in (t1, t2):
            grey = cv2.cvtColor(clip.frames[t], cv2.COLOR_RGB2GRAY)
            mask = cv2.erode((clip.truth.segmentation[t] == SEG_TABLE).astype(np.uint8) * 255, np.ones((5, 5)))
            found.append(sift.detectAndCompute(grey, mask))
        (k1, d1), (k2, d2) = found
        if d1 is None or d2 is None:
            continue
        matches = cv2.BFMatcher().knnMatch(d1, d2, k=2)
        good = [m for m, n in (p for p in matches if len(p) == 2) if m.distance < 0.8 * n.distance]
        if len(good) < 15:  # a smooth photo (petals, sky) after the codec: too few features
            continue
        p1 = np.float32([k1[m.queryIdx].pt for m in good])
        p2 = np.float32([k2[m.trainIdx].pt for m in good])
        h_est, _ = cv2.findHomography(p1, p2, cv2.RANSAC, 2.0)
        truth = clip.truth.plane_to_frame[t2] @ np.linalg.inv(clip.truth.plane_to_frame[t1])
        grid = np.stack(np.meshgrid(np.linspace(16, 112, 5), np.linspace(16, 112, 5)), -1).reshape(-1, 2)
        err = np.linalg.norm(_apply(h_est, grid) - _apply(truth, grid), axis=1)
        assert np.median(err) < 1.5, (clip.truth.background, err)
        checked += 1
    assert checked >= 2, [c.truth.background for c in clips]


def test_boxes_and_contact_points_agree_with_the_segmentation(clips):
    for clip in clips:
        tr = clip.truth
        for t in range(len(clip.frames)):
            assert np.array_equal(tr.hand_box[t], _box(tr.segmentation[t] == SEG_HAND))
            vis_obj = tr.segmentation[t] == SEG_OBJECT
            if vis_obj.any():  # the visible object lies inside the whole object's box
                b = _box(vis_obj)
                assert np.all(b[:2] >= tr.object_box[t, :2]) and np.all(b[2:] <= tr.object_box[t, 2:])
            pts = tr.contact_points[t]
            if len(pts):
                for box in (tr.hand_box[t], tr.object_box[t]):
                    assert np.all(pts >= box[:2] - 1.5) and np.all(pts <= box[2:] + 1.5)
        assert tr.contact_frame == -1 or (tr.contact_state[tr.contact_frame:] > 0).all()


def test_every_skin_band_and_several_kinds_occur(many):
    bands = Counter(c.truth.skin_band for c in many)
    kinds = Counter(c.truth.background_kind for c in many)
    assert set(bands) == set(looks.SKIN_BANDS), bands
    assert len(kinds) >= 3 and set(kinds) <= set(photos.BACKGROUND_KINDS), kinds
    assert kinds["wood"] + kinds["skin_toned"] + kinds["warm"] >= len(many) // 2, kinds  # the hard cases
    for c in many:
        assert c.truth.skin_band == looks.skin_band(c.truth.skin_rgb)
        assert c.truth.background.startswith(("skimage:", "sklearn:"))


def test_the_dark_band_is_dark_in_the_pixels():
    """The rendered hand (median pixel, no lighting or codec) is as dark as its band says."""
    cfg = SyntheticConfig(frames_per_clip=8, frame_size=(64, 64), seed=4, codec="none", lighting=0.0)
    seen: dict[str, list] = {}
    for i in range(12):
        c = generate_clip(cfg, i)
        hand = np.median(c.frames[0][c.truth.segmentation[0] == SEG_HAND], axis=0)
        lab = cv2.cvtColor(np.float32(hand).reshape(1, 1, 3) / 255, cv2.COLOR_RGB2Lab)[0, 0]
        seen.setdefault(c.truth.skin_band, []).append((looks.ita(hand), float(lab[0])))
    assert set(seen) == set(looks.SKIN_BANDS), seen
    assert max(ita for ita, _ in seen["dark"]) <= 10, seen
    assert max(L for _, L in seen["dark"]) < min(L for _, L in seen["light"]), seen
    for s in range(60):
        tone, band = looks.sample_skin_tone(np.random.default_rng(s))
        assert (looks.ita(tone) <= 10) == (band == "dark")


def test_procedural_truth_names_its_world():
    clip = generate_clip(SyntheticConfig(frames_per_clip=8, frame_size=(64, 64), style="procedural"), 0)
    assert (clip.truth.background, clip.truth.background_kind) == ("procedural", "procedural")
    assert clip.truth.skin_band == looks.skin_band(clip.truth.skin_rgb)


def test_codec_round_trip_changes_pixels_not_frame_count(clips):
    frames = generate_clip(SyntheticConfig(frames_per_clip=40, seed=5, codec="none"), 0).frames
    for codec, (lo, hi) in {"mp4v": (30.0, 40.0), "jpeg": (27.0, 40.0)}.items():
        out = realism.apply_codec(frames, codec, 30)
        assert out.shape == frames.shape
        quality = np.mean([realism.psnr(a, b) for a, b in zip(frames, out)])
        assert lo < quality < hi, (codec, quality)
        assert np.array_equal(out, realism.apply_codec(frames, codec, 30))  # deterministic
    assert realism.apply_codec(frames, "none", 30) is frames
    # The default clip is the codec's output: it differs from the uncompressed one.
    assert not np.array_equal(clips[0].frames, frames)


def test_lighting_changes_brightness_within_a_clip():
    base = dict(frames_per_clip=40, seed=5, codec="none", motion_blur=0.0)
    lit = generate_clip(SyntheticConfig(**base, lighting=1.0), 0).frames.astype(float)
    flat = generate_clip(SyntheticConfig(**base, lighting=0.0), 0).frames.astype(float)
    ratio = lit.mean(axis=(1, 2, 3)) / flat.mean(axis=(1, 2, 3))
    assert ratio.max() / ratio.min() > 1.1, ratio
    assert (lit >= 255).mean() < 0.05  # most of the frame never clips


def test_motion_blur_kernel_is_centred():
    k = realism.line_kernel(np.array([5.0, 2.0]))
    ys, xs = np.mgrid[0:k.shape[0], 0:k.shape[1]]
    centre = (k.shape[0] - 1) / 2
    assert k.sum() == pytest.approx(1.0)
    assert (k * xs).sum() == pytest.approx(centre, abs=1e-5) and (k * ys).sum() == pytest.approx(centre, abs=1e-5)
    assert realism.line_kernel(np.array([0.2, 0.1])) is None


def _write_photos(folder):
    (folder / "sub").mkdir(parents=True)
    cv2.imwrite(str(folder / "coffee.png"), skimage.data.coffee()[:, :, ::-1])
    cv2.imwrite(str(folder / "sub" / "chelsea.jpg"), skimage.data.chelsea()[:, :, ::-1])
    (folder / "notes.txt").write_text("not an image")


def test_a_user_backgrounds_folder_is_used(tmp_path):
    _write_photos(tmp_path / "bg")
    cfg = IngestConfig(synthetic=SyntheticConfig(n_clips=3, frames_per_clip=32, backgrounds="bg"))
    run_ingest(cfg, tmp_path / "clips", base_dir=tmp_path)  # relative to the repo root
    gt = pq.read_table(contract.ClipsLayout(tmp_path / "clips").ground_truth).to_pandas()
    assert set(gt["background"]) <= {"user:coffee.png", "user:sub/chelsea.jpg"}
    assert set(gt["skin_band"]) <= set(looks.SKIN_BANDS) and len(gt["skin_rgb"].iloc[0]) == 3
    assert set(gt["background_kind"]) <= set(photos.BACKGROUND_KINDS)


def test_a_bad_backgrounds_folder_names_the_param(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "a.txt").write_text("x")
    for folder in (tmp_path / "empty", tmp_path / "missing"):
        with pytest.raises(ValueError, match="ingest.synthetic.backgrounds"):
            generate_clip(SyntheticConfig(frames_per_clip=8, backgrounds=str(folder)), 0)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31), index=st.integers(0, 500), codec=st.sampled_from(realism.CODECS))
def test_truth_invariants_hold_for_any_seed(seed, index, codec):
    cfg = SyntheticConfig(frames_per_clip=12, frame_size=(48, 64), seed=seed, codec=codec)
    clip = generate_clip(cfg, index)
    tr = clip.truth
    height, width = cfg.frame_size
    assert clip.frames.shape == (12, height, width, 3) and clip.frames.dtype == np.uint8
    assert np.all(tr.wrist_xy >= 0) and np.all(tr.wrist_xy[:, 0] <= width - 1) and np.all(tr.wrist_xy[:, 1] <= height - 1)
    for t in range(12):
        assert np.array_equal(tr.hand_box[t], _box(tr.segmentation[t] == SEG_HAND))
        pts = tr.contact_points[t]
        assert (len(pts) > 0) == (tr.contact_state[t] > 0)
    assert tr.skin_band == looks.skin_band(tr.skin_rgb) and tr.skin_rgb.shape == (3,)
    assert tr.background_kind in photos.BACKGROUND_KINDS and tr.background.startswith(("skimage:", "sklearn:"))
