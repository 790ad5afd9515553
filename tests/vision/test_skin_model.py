"""The per-clip skin model on real photographs (scikit-image's and scikit-learn's bundled photos).

The backgrounds are real photos whose colours the fixed skin boxes accept almost everywhere
(coffee and a wooden table in warm light, an orange cat) and one that they mostly reject; the
hand is a drawn, shaded palm with a forearm to the frame border, in tones from very light to
very dark. What this cannot show: a real hand's texture and articulation, or a background that
has the hand's exact colour *and* brightness (the last test bounds what happens then).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import skimage.data
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.datasets import load_sample_image

from hrp_pipeline.vision.skin import skin_mask
from hrp_pipeline.vision.skin_model import MAX_BACKGROUND_SHARE, ClipSkinModel, hand_connected_skin

SIZE = 128
TONES = {"very light": (245, 214, 190), "light": (225, 175, 140), "medium": (176, 120, 84),
         "dark": (110, 70, 48), "very dark": (62, 42, 32)}


def photo(name: str) -> np.ndarray:
    image = load_sample_image(name) if name.endswith(".jpg") else getattr(skimage.data, name)()
    return cv2.resize(np.ascontiguousarray(image[..., :3]), (SIZE, SIZE), interpolation=cv2.INTER_AREA)


def draw_hand(background: np.ndarray, tone, centre=(64, 70), angle=30.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A shaded palm (ellipse) and a forearm running to the right border; (frame, hand truth, arm truth)."""
    hand = np.zeros(background.shape[:2], np.uint8)
    cv2.ellipse(hand, centre, (20, 13), angle, 0, 360, 1, -1)
    arm = np.zeros_like(hand)
    cv2.rectangle(arm, (centre[0] + 8, centre[1] + 2), (SIZE - 1, centre[1] + 18), 1, -1)
    arm &= ~hand
    skin = hand | arm
    shade = cv2.GaussianBlur(skin.astype(np.float32), (0, 0), 3) * 0.3 + 0.7
    frame = np.where(skin[..., None] > 0, np.asarray(tone, np.float32) * shade[..., None], background)
    return np.clip(frame, 0, 255).astype(np.uint8), hand.astype(bool), arm.astype(bool)


def hand_box(hand: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(hand)
    return np.array([[xs.min(), ys.min(), xs.max(), ys.max()]], float)


@pytest.mark.parametrize("name", ["coffee", "chelsea", "china.jpg", "rocket"])
@pytest.mark.parametrize("tone", sorted(TONES))
def test_hand_is_found_and_background_is_not_on_real_photos(name: str, tone: str) -> None:
    frame, hand, arm = draw_hand(photo(name), TONES[tone])
    model = ClipSkinModel.fit([frame], [hand_box(hand)])
    mask = model.mask(frame)
    truth = hand | arm
    assert (mask & hand).sum() / hand.sum() > 0.6, "most of the palm is skin"
    assert mask[~truth].mean() <= MAX_BACKGROUND_SHARE + 0.02, "the background is not"


def test_the_fixed_colour_boxes_fail_where_the_model_does_not() -> None:
    """The failure the model exists for: coffee on wood in warm light is 'skin' to the boxes."""
    frame, hand, arm = draw_hand(photo("coffee"), TONES["medium"])
    assert skin_mask(frame)[~(hand | arm)].mean() > 0.9
    model = ClipSkinModel.fit([frame], [hand_box(hand)])
    assert model.mask(frame)[~(hand | arm)].mean() < 0.1


def test_forearm_is_the_skin_connected_to_the_hand_box() -> None:
    frame, hand, arm = draw_hand(photo("astronaut"), TONES["dark"])
    # A second, unconnected skin-coloured blob far from the hand is not a forearm.
    cv2.circle(frame, (15, 15), 8, TONES["dark"], -1)
    box = hand_box(hand)
    model = ClipSkinModel.fit([frame], [box])
    connected = hand_connected_skin(model.mask(frame), box, max_share=0.3)
    assert connected is not None
    assert (connected & arm).sum() / arm.sum() > 0.6
    assert not connected[:25, :25].any()


def test_implausibly_large_connected_skin_is_refused() -> None:
    skin = np.zeros((SIZE, SIZE), bool)
    skin[20:, :] = True  # "skin" over 84 % of the frame, touching the hand box
    assert hand_connected_skin(skin, np.array([[40, 60, 70, 90]]), max_share=0.25) is None
    small = np.zeros_like(skin)
    small[60:90, 40:128] = True
    assert hand_connected_skin(small, np.array([[40, 60, 70, 90]]), max_share=0.25) is not None


def test_a_table_of_the_hands_own_colour_is_reported_ambiguous_and_still_bounded() -> None:
    tone = TONES["medium"]
    rng = np.random.default_rng(0)
    table = np.clip(np.asarray(tone, np.float32) + rng.normal(0, 3, (SIZE, SIZE, 3)), 0, 255)
    frame, hand, arm = draw_hand(table.astype(np.uint8), tone)
    model = ClipSkinModel.fit([frame], [hand_box(hand)])
    assert model.ambiguity > 0.5
    assert model.mask(frame)[~(hand | arm)].mean() <= MAX_BACKGROUND_SHARE + 0.05


def test_no_boxes_no_model() -> None:
    frame = photo("coffee")
    assert ClipSkinModel.fit([frame], [np.zeros((0, 4))]) is None
    with pytest.raises(ValueError, match="hand-box"):
        ClipSkinModel.fit([frame, frame], [np.zeros((0, 4))])


@settings(max_examples=25, deadline=None)
@given(
    name=st.sampled_from(["coffee", "chelsea", "china.jpg", "flower.jpg", "astronaut", "immunohistochemistry"]),
    rgb=st.tuples(st.integers(45, 250), st.integers(28, 215), st.integers(20, 195)),
    x=st.integers(40, 80), y=st.integers(40, 80), angle=st.floats(0, 180),
)
def test_background_share_is_bounded_for_any_photo_and_skin_tone(name, rgb, x, y, angle) -> None:
    """However the photo and the tone meet, the model never calls much of the background skin."""
    r = max(rgb)
    tone = (r, min(rgb[1], r), min(rgb[2], rgb[1], r))  # skin-like ordering R >= G >= B
    frame, hand, arm = draw_hand(photo(name), tone, centre=(x, y), angle=angle)
    model = ClipSkinModel.fit([frame], [hand_box(hand)])
    background = ~cv2.dilate((hand | arm).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert model.mask(frame)[background].mean() <= MAX_BACKGROUND_SHARE + 0.05


def test_a_model_learned_from_seed_pixels_finds_the_rest_of_the_hand() -> None:
    """Seeds covering part of the palm (a colour cluster's share of it) give the whole hand back."""
    frame, hand, arm = draw_hand(photo("chelsea"), TONES["dark"])
    seed = hand.copy()
    seed[:, : int(np.nonzero(hand)[1].mean())] = False  # half of the palm only
    model = ClipSkinModel.fit_masks([frame], {0: seed})
    mask = model.mask(frame)
    assert (mask & hand).sum() / hand.sum() > 0.8
    assert mask[~(hand | arm)].mean() <= MAX_BACKGROUND_SHARE + 0.02


def test_the_colour_boxes_are_trusted_only_where_they_isolate_the_hand() -> None:
    from hrp_pipeline.vision.skin_model import boxes_isolate_skin

    rng = np.random.default_rng(0)
    blue = np.clip(rng.normal([70, 90, 150], 12, (SIZE, SIZE, 3)), 0, 255).astype(np.uint8)
    for background, expected in ((blue, True), (photo("coffee"), False)):
        frame, hand, _ = draw_hand(background, TONES["medium"])
        assert boxes_isolate_skin([frame], [hand_box(hand)]) is expected
    assert boxes_isolate_skin([blue], [np.zeros((0, 4))]) is False  # no hand: nothing to trust


def test_distances_are_einsums_to_the_bit() -> None:
    # _d2 sums its nine terms in np.einsum's order: the same float32 distances for a photo's Lab
    # colours (what ClipSkinModel.mask thresholds), the same float64 ones for the fit's samples.
    from hrp_pipeline.vision.skin_model import _d2, lab

    rng = np.random.default_rng(0)
    inv_cov = np.linalg.inv(np.cov(rng.normal(size=(50, 3)) * 9, rowvar=False) + np.eye(3))
    mean = np.array([55.0, 18.0, 22.0])
    for name in ("coffee", "chelsea", "china.jpg"):
        colours = lab(photo(name))
        reference = np.einsum("...i,ij,...j->...", colours - mean.astype(np.float32), inv_cov.astype(np.float32),
                              colours - mean.astype(np.float32))
        assert np.array_equal(_d2(colours, mean.astype(np.float32), inv_cov.astype(np.float32)), reference)
        samples = colours.reshape(-1, 3).astype(np.float64)
        assert np.array_equal(_d2(samples, mean, inv_cov),
                              np.einsum("...i,ij,...j->...", samples - mean, inv_cov, samples - mean))


def test_lab_is_the_per_pixel_conversion_whatever_the_layout() -> None:
    # lab converts an image as one row of pixels; each pixel's Lab is what OpenCV gives it alone.
    from hrp_pipeline.vision.skin_model import lab

    image = photo("china.jpg")
    scale = np.float32(1.0 / 255.0)
    alone = np.stack([cv2.cvtColor(image[r:r + 1, c:c + 1].astype(np.float32) * scale, cv2.COLOR_RGB2Lab)[0, 0]
                      for r, c in np.random.default_rng(0).integers(0, SIZE, (200, 2))])
    picked = lab(image)[tuple(np.random.default_rng(0).integers(0, SIZE, (200, 2)).T)]
    assert np.array_equal(picked, alone)
    assert lab(image[:5, :7]).shape == (5, 7, 3) and lab(image.reshape(-1, 3)).shape == (SIZE * SIZE, 3)
