"""Seed clusters on photo tables: the pixels they call a hand are the hand's (checked against the segmentation)."""

from __future__ import annotations

import numpy as np

from hrp_pipeline.detect.seeds import SKIN_CHROMA, SKIN_HUE_DEG, _in_skin_locus, seed_components
from hrp_pipeline.worlds.synthetic import SyntheticConfig, generate_clip
from hrp_pipeline.worlds.truth import SEG_ARM, SEG_HAND
from hrp_pipeline.vision.skin_model import lab


def test_seed_pixels_are_hand_pixels_on_photo_tables():
    config = SyntheticConfig(n_clips=6, frames_per_clip=48)
    precisions = []
    for index in range(config.n_clips):
        clip = generate_clip(config, index)
        seeds = seed_components(clip.frames, min_frames=5)
        skin = np.isin(clip.truth.segmentation, (SEG_HAND, SEG_ARM))
        if seeds:
            precisions.append(np.median([skin[t][mask].mean() for t, mask in seeds.items()]))
    assert len(precisions) >= 4, "seed clusters in most clips"
    assert np.median(precisions) >= 0.9, precisions


def test_the_skin_locus_holds_every_skin_band_and_not_bright_colours():
    tones = {"very light": (245, 214, 190), "medium": (176, 120, 84), "very dark": (62, 42, 32)}
    for name, rgb in tones.items():
        assert _in_skin_locus(lab(np.array([[rgb]], np.uint8))[0, 0]), (name, SKIN_HUE_DEG, SKIN_CHROMA)
    for rgb in ((220, 30, 30), (240, 200, 20), (60, 160, 60), (128, 128, 128)):
        assert not _in_skin_locus(lab(np.array([[rgb]], np.uint8))[0, 0]), rgb

