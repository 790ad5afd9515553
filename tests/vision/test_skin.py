"""Skin segmentation: a skin-coloured blob on a grey/blue texture, and shape/dtype properties."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hrp_pipeline.vision.skin import kernel_sizes, skin_color_mask, skin_mask


def blob_scene(seed: int, tone: tuple[int, int, int], size: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """A textured grey/blue background with a shaded skin-toned ellipse; returns (rgb, truth)."""
    rng = np.random.default_rng(seed)
    grey = rng.uniform(70, 200, (size // 8, size // 8)).astype(np.float32)
    grey = cv2.resize(grey, (size, size), interpolation=cv2.INTER_NEAREST)
    img = np.stack([grey, grey, grey + 12], -1)  # slightly blue greys
    for _ in range(40):  # blue and teal patches
        centre = tuple(int(v) for v in rng.integers(0, size, 2))
        colour = (float(rng.uniform(10, 60)), float(rng.uniform(60, 160)), float(rng.uniform(150, 230)))
        cv2.circle(img, centre, int(rng.integers(2, 10)), colour, -1)
    truth = np.zeros((size, size), np.uint8)
    cv2.ellipse(truth, (size // 2, size // 2), (size // 5, size // 8), 30, 0, 360, 1, -1)
    shade = cv2.GaussianBlur(truth.astype(np.float32), (0, 0), 3) * 0.3 + 0.7
    skin = np.asarray(tone, np.float32) * shade[..., None]
    img = np.where(truth[..., None] > 0, skin, img)
    img += rng.normal(0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), truth.astype(bool)


@pytest.mark.parametrize("tone", [(230, 185, 150), (200, 140, 100), (150, 95, 65)])
@pytest.mark.parametrize("seed", [0, 1])
def test_blob_is_skin_and_background_is_not(seed: int, tone: tuple[int, int, int]) -> None:
    rgb, truth = blob_scene(seed, tone)
    mask = skin_mask(rgb)
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert iou > 0.8, iou
    assert mask[~truth].mean() < 0.01


def test_noise_specks_are_removed_and_holes_filled() -> None:
    rgb, truth = blob_scene(2, (200, 140, 100))
    rgb[5, 5] = rgb[100, 20] = (200, 140, 100)  # isolated skin-coloured pixels on the table
    centre = np.argwhere(truth).mean(0).astype(int)
    rgb[centre[0], centre[1]] = (40, 80, 200)  # a one-pixel hole in the hand
    raw, mask = skin_color_mask(rgb), skin_mask(rgb)
    assert raw[5, 5] and raw[100, 20] and not raw[tuple(centre)]
    assert not mask[5, 5] and not mask[100, 20] and mask[tuple(centre)]


def test_colour_boxes() -> None:
    # One skin tone per box only: HSV-only (a saturated orange) and YCrCb-only colours.
    colours = {(255, 140, 0): True, (120, 120, 120): False, (40, 80, 200): False, (40, 160, 60): False,
               (224, 172, 140): True}
    for colour, expected in colours.items():
        img = np.full((8, 8, 3), colour, np.uint8)
        assert skin_color_mask(img).all() == expected, colour


def test_input_is_not_modified_and_bad_input_is_rejected() -> None:
    rgb, _ = blob_scene(0, (200, 140, 100), size=64)
    before = rgb.copy()
    skin_mask(rgb)
    assert np.array_equal(rgb, before)
    with pytest.raises(ValueError, match="uint8 RGB"):
        skin_mask(rgb.astype(np.float32))
    with pytest.raises(ValueError, match="uint8 RGB"):
        skin_mask(rgb[..., 0])


def test_kernels_grow_with_the_image() -> None:
    assert kernel_sizes(128, 128) == (3, 3)
    k_open, k_close = kernel_sizes(1080, 1920)
    assert k_open % 2 == 1 and k_close % 2 == 1 and k_close > k_open > 3


@settings(max_examples=60, deadline=None)
@given(
    arrays(
        np.uint8,
        st.tuples(st.integers(1, 48), st.integers(1, 48), st.just(3)),
        elements=st.integers(0, 255),
    )
)
def test_mask_shape_and_dtype(rgb: np.ndarray) -> None:
    mask = skin_mask(rgb)
    assert mask.shape == rgb.shape[:2]
    assert mask.dtype == bool
