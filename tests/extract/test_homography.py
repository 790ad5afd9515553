"""Homographies: hand-derived projections, properties of composition, synthetic ground truth."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hrp_pipeline.extract.homography import (
    CHAIN_SELF_INLIERS,
    Features,
    HomographyChain,
    HomographyConfig,
    PairEstimate,
    _ratio_matches,
    background_mask,
    estimate_homography,
    sift_features,
)
from hrp_pipeline.extract.projection import is_plausible, project_box, project_points
from hrp_pipeline.worlds.synthetic import SyntheticConfig, generate_clip

FRAME_HW = (128, 128)


def _norm(H: np.ndarray) -> np.ndarray:
    return H / H[2, 2]


# --------------------------------------------------------------------------------------------
# Config


@pytest.mark.parametrize("field, value", [
    ("ratio", 1.0), ("ratio", 0.0), ("ransac_px", 0.0), ("ransac_px", math.inf), ("min_inliers", 3),
    ("min_inliers", 15.5), ("max_features", -1), ("mask_margin_px", -1), ("max_chain", 0), ("max_chain", True),
])
def test_config_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        HomographyConfig(**{field: value})


# --------------------------------------------------------------------------------------------
# Hand-derived projections and plausibility


def test_translation_and_scale_written_by_hand():
    H = np.array([[2.0, 0.0, 5.0], [0.0, 2.0, -3.0], [0.0, 0.0, 1.0]])  # x' = 2x + 5, y' = 2y - 3
    pts = np.array([[1.0, 1.0], [0.0, 0.0], [10.0, -4.0]])
    expected = np.array([[7.0, -1.0], [5.0, -3.0], [25.0, -11.0]])
    np.testing.assert_allclose(project_points(H, pts), expected)
    np.testing.assert_allclose(project_points(3.0 * H, pts), expected)  # defined up to scale


def test_perspective_divides_and_points_at_infinity_are_nan():
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.01, 0.0, 1.0]])  # w = 1 + x / 100
    out = project_points(H, np.array([[100.0, 40.0], [-100.0, 5.0], [-200.0, 0.0], [np.nan, 1.0]]))
    np.testing.assert_allclose(out[0], [50.0, 20.0])  # w = 2
    assert np.isnan(out[1:]).all()  # w = 0, w = -1 (behind), NaN in


def test_project_box_of_a_rotated_square_is_its_bounding_box():
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    H = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    r2 = math.sqrt(2.0)
    # Corners (0,0), (2,0), (2,2), (0,2) go to (0,0), (r2,r2), (0,2 r2), (-r2,r2).
    np.testing.assert_allclose(project_box(H, np.array([0.0, 0.0, 2.0, 2.0])), [-r2, 0.0, r2, 2 * r2], atol=1e-12)
    np.testing.assert_allclose(project_box(np.eye(3), np.array([1.0, 2.0, 3.0, 4.0])), [1.0, 2.0, 3.0, 4.0])


def test_project_box_is_nan_when_a_corner_goes_to_infinity():
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.01, 0.0, 1.0]])  # w = 0 at x = 100
    assert np.isnan(project_box(H, np.array([10.0, 10.0, 120.0, 20.0]))).all()
    assert np.isfinite(project_box(H, np.array([10.0, 10.0, 50.0, 20.0]))).all()


def _about_centre(A: np.ndarray, hw: tuple[int, int] = FRAME_HW) -> np.ndarray:
    """The 3x3 ``A`` applied about the frame's centre."""
    cx, cy = (hw[1] - 1) / 2, (hw[0] - 1) / 2
    shift = np.array([[1.0, 0.0, cx], [0.0, 1.0, cy], [0.0, 0.0, 1.0]])
    return shift @ A @ np.linalg.inv(shift)


@pytest.mark.parametrize("H, expected", [
    (np.eye(3), True),
    (_about_centre(np.diag([1.8, 1.8, 1.0])), True),  # area x 3.24
    (_about_centre(np.diag([0.55, 0.55, 1.0])), True),  # area x 0.30
    (np.array([[1.0, 0.02, 3.0], [-0.01, 1.0, -2.0], [1e-4, -2e-4, 1.0]]), True),  # a real motion
    (np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), False),  # rank 2: frame -> a line
    (np.array([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0], [0.0, 0.0, 1.0]]), False),  # rank 2, another way
    (np.array([[-1.0, 0.0, 127.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), False),  # mirror flip, det < 0
    (_about_centre(np.diag([3.0, 3.0, 1.0])), False),  # zoom: area x 9
    (_about_centre(np.diag([0.4, 0.4, 1.0])), False),  # zoom out: area x 0.16
    (np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0 / 127, 0.0, 1.0]]), False),  # right corners at infinity
    (np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.5 / 127, 0.0, 1.0]]), False),  # ... and behind
    (np.full((3, 3), np.nan), False),
])
def test_is_plausible_by_hand(H, expected):
    assert is_plausible(H, FRAME_HW) is expected


def test_is_plausible_does_not_depend_on_scale_or_sign():
    H = np.array([[1.0, 0.02, 3.0], [-0.01, 1.0, -2.0], [1e-4, -2e-4, 1.0]])
    assert is_plausible(-2.5 * H, FRAME_HW) and is_plausible(1e-3 * H, FRAME_HW)
    assert not is_plausible(None, FRAME_HW)


def test_background_mask_blanks_boxes_grown_by_the_margin():
    mask = background_mask((64, 80), np.array([[10.0, 20.0, 30.0, 40.0], [75.5, -5.0, 90.0, 3.2]]), margin_px=2)
    assert mask.dtype == np.uint8 and mask.shape == (64, 80)
    expected = np.full((64, 80), 255, np.uint8)
    expected[18:43, 8:33] = 0  # rows 18..42, columns 8..32
    expected[0:7, 73:80] = 0  # clipped at the frame's edges; 75.5 - 2 rounds out to 73, 3.2 + 2 to row 6
    np.testing.assert_array_equal(mask, expected)
    np.testing.assert_array_equal(background_mask((8, 8), [], 4), np.full((8, 8), 255, np.uint8))
    np.testing.assert_array_equal(background_mask((8, 8), np.zeros((0, 4)), 4), np.full((8, 8), 255, np.uint8))
    with pytest.raises(ValueError, match="finite"):
        background_mask((8, 8), [[np.nan, 0, 1, 1]], 0)
    with pytest.raises(ValueError, match="x1 <= x2"):
        background_mask((8, 8), [[3, 0, 1, 1]], 0)


# --------------------------------------------------------------------------------------------
# Properties (hypothesis)


@st.composite
def homographies(draw) -> np.ndarray:
    """Well-conditioned frame-to-frame motions of a 128x128 frame (rotation, zoom, shear, tilt)."""
    angle = draw(st.floats(-0.3, 0.3))
    zoom = draw(st.floats(0.8, 1.25))
    shear = draw(st.floats(-0.1, 0.1))
    tx, ty = draw(st.floats(-20, 20)), draw(st.floats(-20, 20))
    px, py = draw(st.floats(-1e-3, 1e-3)), draw(st.floats(-1e-3, 1e-3))
    c, s = math.cos(angle), math.sin(angle)
    A = np.array([[zoom * c, -zoom * s + shear, tx], [zoom * s, zoom * c, ty], [px, py, 1.0]])
    return _about_centre(A)


points_in_frame = st.lists(st.tuples(st.floats(0, 127), st.floats(0, 127)), min_size=1, max_size=20).map(
    lambda p: np.array(p, dtype=np.float64))


@settings(max_examples=60, deadline=None)
@given(homographies(), points_in_frame)
def test_projection_round_trip(H, pts):
    back = project_points(H, project_points(np.linalg.inv(H), pts))
    np.testing.assert_allclose(back, pts, atol=1e-8)


@st.composite
def chains(draw) -> tuple[list[PairEstimate], int]:
    n_links = draw(st.integers(0, 14))
    pairs = []
    for _ in range(n_links):
        if draw(st.floats(0, 1)) < 0.15:
            pairs.append(PairEstimate(None, draw(st.integers(0, 14)), 0))
        else:
            scale = draw(st.floats(0.5, 3.0))  # links need not be normalised
            inliers = draw(st.integers(15, 500))
            pairs.append(PairEstimate(scale * draw(homographies()), inliers, inliers))
    return pairs, draw(st.integers(1, 6))


@settings(max_examples=60, deadline=None)
@given(chains())
def test_chain_equals_direct_product_and_inverts(case):
    pairs, max_chain = case
    chain = HomographyChain(pairs, max_chain=max_chain)
    assert chain.n_frames == len(pairs) + 1
    for a in range(chain.n_frames):
        for b in range(chain.n_frames):
            H, n = chain.between(a, b)
            if a == b:
                np.testing.assert_array_equal(H, np.eye(3))
                assert n == CHAIN_SELF_INLIERS
                continue
            lo, hi = min(a, b), max(a, b)
            links = pairs[lo:hi]
            if hi - lo > max_chain or any(p.H is None for p in links):
                assert H is None and n == 0
                continue
            direct = np.eye(3)
            for p in links:
                direct = p.H @ direct
            direct = _norm(direct if a < b else np.linalg.inv(direct))
            assert H.dtype == np.float64 and H[2, 2] == pytest.approx(1.0)
            np.testing.assert_allclose(H, direct, rtol=1e-9, atol=1e-9)
            assert n == min(p.n_inliers for p in links)
            back, _ = chain.between(b, a)
            np.testing.assert_allclose(_norm(H @ back), np.eye(3), atol=1e-9)


def test_long_chains_keep_their_precision():
    # 3000 mild random motions: H_{0->t} becomes ill-conditioned (cond ~ 1e17 here), so
    # G_b inv(G_a) with G_t = H_{0->t} would be off by ~1 at the clip's end; composing from
    # block anchors keeps every product short.
    rng = np.random.default_rng(0)
    links = []
    for _ in range(3000):
        c, s = math.cos(rng.uniform(-0.05, 0.05)), math.sin(rng.uniform(-0.05, 0.05))
        zoom = rng.uniform(0.97, 1.05)
        A = np.array([[zoom * c, -zoom * s + rng.uniform(-0.02, 0.02), rng.uniform(-3, 3)],
                      [zoom * s, zoom * c, rng.uniform(-3, 3)],
                      [rng.uniform(-1e-4, 1e-4), rng.uniform(-1e-4, 1e-4), 1.0]])
        links.append(_about_centre(A))
    chain = HomographyChain([PairEstimate(H, 20, 20) for H in links], max_chain=60)
    for a in (0, 1000, 2900, 2939):
        direct = np.eye(3)
        for H in links[a:a + 60]:
            direct = H @ direct
        np.testing.assert_allclose(chain.between(a, a + 60)[0], _norm(direct), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(chain.between(a + 60, a)[0], _norm(np.linalg.inv(direct)), rtol=1e-9, atol=1e-9)


def test_chain_rejects_out_of_range_frames_and_bad_links():
    chain = HomographyChain([PairEstimate(np.eye(3), 20, 20)] * 3)
    assert chain.n_frames == 4
    with pytest.raises(IndexError):
        chain.between(0, 4)
    with pytest.raises(IndexError):
        chain.between(-1, 0)
    with pytest.raises(ValueError, match="invertible"):
        HomographyChain([PairEstimate(np.zeros((3, 3)), 20, 20)])


# --------------------------------------------------------------------------------------------
# Matching on hand-built features


def _hand_built_pair(points: np.ndarray, H: np.ndarray, seed: int = 0) -> tuple[Features, Features]:
    """Features at ``points`` and at their images under ``H``, with the same distinct descriptors."""
    rng = np.random.default_rng(seed)
    descriptors = rng.uniform(0, 100, size=(len(points), 128)).astype(np.float32)
    return (Features(points.astype(np.float32), descriptors, FRAME_HW),
            Features(project_points(H, points).astype(np.float32), descriptors, FRAME_HW))


H_SMALL = np.array([[1.01, 0.02, 3.0], [-0.015, 0.99, -2.0], [1e-4, -5e-5, 1.0]])


def test_spread_matches_recover_the_homography():
    # The positive control for the collinear case below: same construction, points on a grid.
    ys, xs = np.mgrid[10:120:12, 10:120:12]
    a, b = _hand_built_pair(np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64), H_SMALL)
    est = estimate_homography(a, b, HomographyConfig())
    assert est.n_matches == len(a) == est.n_inliers
    np.testing.assert_allclose(est.H, _norm(H_SMALL), atol=1e-4)


@pytest.mark.parametrize("noise_px", [0.0, 0.5])
def test_collinear_matches_give_no_homography(noise_px):
    x = np.linspace(5, 120, 40)
    a, b = _hand_built_pair(np.stack([x, 0.5 * x + 20], 1), H_SMALL)
    jitter = np.random.default_rng(1).normal(0, noise_px, size=b.points.shape).astype(np.float32)
    b = Features(b.points + jitter, b.descriptors, FRAME_HW)  # a line, to within the noise
    est = estimate_homography(a, b, HomographyConfig())
    assert est.n_matches == 40
    assert est.H is None


def test_too_few_matches_give_no_homography_before_ransac():
    ys, xs = np.mgrid[10:120:40, 10:120:30]  # 3 x 4 = 12 points < 15
    a, b = _hand_built_pair(np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64), H_SMALL)
    assert estimate_homography(a, b, HomographyConfig()) == PairEstimate(None, 12, 0)


def test_textureless_frame_has_no_features_and_no_homography():
    blank = np.full((*FRAME_HW, 3), 127, np.uint8)
    empty = sift_features(blank)
    assert len(empty) == 0 and empty.points.shape == (0, 2) and empty.descriptors.shape == (0, 128)
    est = estimate_homography(empty, empty, HomographyConfig())
    assert est.H is None and est.n_matches == 0 and est.n_inliers == 0


# --------------------------------------------------------------------------------------------
# Against the synthetic source's exact ground truth


@pytest.fixture(scope="module")
def clips():
    config = SyntheticConfig(n_clips=2, frames_per_clip=40, style="procedural")
    return [generate_clip(config, k) for k in range(config.n_clips)]


def _truth_masks(clip, config: HomographyConfig) -> list[np.ndarray]:
    truth = clip.truth
    return [background_mask(FRAME_HW, [truth.hand_box[t], truth.object_box[t]], config.mask_margin_px)
            for t in range(len(clip.frames))]


def _true_h(clip, a: int, b: int) -> np.ndarray:
    P = clip.truth.plane_to_frame
    return P[b] @ np.linalg.inv(P[a])


GRID = np.stack(np.meshgrid(np.arange(8.0, 128, 16), np.arange(8.0, 128, 16)), -1).reshape(-1, 2)


def _median_error(H: np.ndarray, H_true: np.ndarray) -> float:
    return float(np.median(np.linalg.norm(project_points(H, GRID) - project_points(H_true, GRID), axis=1)))


def test_features_avoid_the_mask(clips):
    clip, config = clips[0], HomographyConfig()
    mask = _truth_masks(clip, config)[0]
    features = sift_features(clip.frames[0], mask, config)
    assert len(features) > 50
    cols, rows = np.round(features.points).astype(int).T
    assert np.all(mask[np.clip(rows, 0, 127), np.clip(cols, 0, 127)] == 255)


def _opencv_ratio_matches(a, b, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """The reference: OpenCV's brute-force matcher, k = 2, Lowe's ratio test."""
    ia, ib = [], []
    for pair in cv2.BFMatcher(cv2.NORM_L2).knnMatch(a.descriptors, b.descriptors, k=2):
        if len(pair) == 2 and pair[0].distance < ratio * pair[1].distance:
            ia.append(pair[0].queryIdx)
            ib.append(pair[0].trainIdx)
    return np.asarray(ia, np.intp), np.asarray(ib, np.intp)


def test_matches_are_exactly_opencvs_brute_force_matcher(clips, wood_clips):
    # Frames 1 and 5 apart in both worlds (procedural texture; plain wood at the low contrast),
    # at two ratios: the same matches, in the same order, as cv2.BFMatcher's knnMatch.
    n_pairs = 0
    for frames, contrast in [(clip.frames, 0.04) for clip in clips] + [(c.frames, 0.01) for c in wood_clips]:
        features = [sift_features(frame, contrast=contrast) for frame in frames[:12]]
        for a, b in [(features[t], features[t + gap]) for gap in (1, 5) for t in range(len(features) - gap)]:
            for ratio in (0.7, 0.9):
                ours, reference = _ratio_matches(a, b, ratio), _opencv_ratio_matches(a, b, ratio)
                assert np.array_equal(ours[0], reference[0]) and np.array_equal(ours[1], reference[1])
                n_pairs += len(reference[0]) > 0
    assert n_pairs > 50


def test_chain_matches_the_true_camera_motion(clips):
    # Measured (2 clips, every pair 1 / 10 / 30 frames apart, both directions): worst median
    # error 0.17 / 0.45 / 0.62 px (means 0.04 / 0.15 / 0.25); fewest inliers on a link 79.
    config = HomographyConfig()
    for clip in clips:
        chain = HomographyChain.from_frames(clip.frames, _truth_masks(clip, config), config)
        n = chain.n_frames
        assert n == len(clip.frames)
        for gap in (1, 10, 30):
            for a in range(n - gap):
                for src, dst in ((a, a + gap), (a + gap, a)):
                    H, inliers = chain.between(src, dst)
                    assert H is not None, (clip.clip_id, src, dst)
                    assert inliers >= config.min_inliers
                    error = _median_error(H, _true_h(clip, src, dst))
                    assert error < 1.5, (clip.clip_id, src, dst, error)


def test_blank_frame_splits_the_chain(clips):
    clip, config = clips[0], HomographyConfig()
    frames = clip.frames.copy()
    frames[20] = 127
    masks = _truth_masks(clip, config)
    chain = HomographyChain.from_frames(frames, masks, config)
    assert chain.pairs[19].H is None and chain.pairs[20].H is None
    assert all(p.H is not None for i, p in enumerate(chain.pairs) if i not in (19, 20))
    for a, b in ((10, 30), (30, 10), (19, 21), (19, 20), (20, 21), (0, 39)):
        assert chain.between(a, b) == (None, 0)
    for a, b in ((0, 19), (19, 0), (21, 39), (39, 25)):
        H, inliers = chain.between(a, b)
        assert H is not None and inliers >= config.min_inliers
        assert _median_error(H, _true_h(clip, a, b)) < 1.5
    H, inliers = chain.between(20, 20)
    np.testing.assert_array_equal(H, np.eye(3))
    assert inliers == CHAIN_SELF_INLIERS


def test_max_chain_limits_composition(clips):
    clip, config = clips[0], HomographyConfig(max_chain=5)
    chain = HomographyChain.from_frames(clip.frames[:12], _truth_masks(clip, config)[:12], config)
    assert chain.between(0, 6) == (None, 0) and chain.between(6, 0) == (None, 0)
    for a, b in ((0, 5), (3, 8), (11, 6)):  # across the block anchor at frame 5 and 10
        H, _ = chain.between(a, b)
        assert _median_error(H, _true_h(clip, a, b)) < 1.5


# --------------------------------------------------------------------------------------------
# A low-texture table: MetaWorld's wood at 128 px after a codec round trip (sim_play)


@pytest.fixture(scope="module")
def wood_clips():
    from hrp_pipeline.worlds.sim_play import SimPlayConfig, generate_clip

    config = SimPlayConfig(n_clips=2, frames_per_clip=40)  # 128 px, mp4v round trip: hammer, drawer
    return [generate_clip(config, k) for k in range(config.n_clips)]


def test_faint_keypoints_find_the_camera_motion_on_plain_wood(wood_clips):
    # Measured (these 2 clips, hand and object boxes masked): at SIFT's standard contrast no pair
    # finds a homography; with the low-texture retry 90 and 95 % do, median error 0.84 and
    # 0.77 px against the table plane's true motion (worst link 5.5 px: the scene is not flat).
    # What this cannot show: real wood, real blur, a real head's motion.
    for clip in wood_clips:
        truth = clip.truth
        masks = [background_mask(FRAME_HW, [truth.hand_box[t], truth.object_box[t]], 4) for t in range(len(clip.frames))]
        standard = HomographyChain.from_frames(clip.frames, masks, HomographyConfig(low_texture_contrast=0))
        chain = HomographyChain.from_frames(clip.frames, masks, HomographyConfig())
        found = [t for t, pair in enumerate(chain.pairs) if pair.H is not None]
        assert sum(pair.H is not None for pair in standard.pairs) < 0.2 * len(standard.pairs), clip.task
        assert len(found) >= 0.85 * len(chain.pairs), clip.task
        for t, pair in enumerate(standard.pairs):  # a pair the standard try finds is kept as it is
            if pair.H is not None:
                np.testing.assert_array_equal(chain.pairs[t].H, pair.H)
        errors = [_median_error(chain.pairs[t].H, _true_h(clip, t, t + 1)) for t in found]
        assert np.median(errors) < 1.5, (clip.task, np.median(errors))


def test_low_texture_contrast_must_lie_below_the_standard_threshold():
    for value in (-0.01, 0.04, True, "0.01"):
        with pytest.raises(ValueError, match="low_texture_contrast"):
            HomographyConfig(low_texture_contrast=value)
    assert HomographyConfig(low_texture_contrast=0).low_texture_contrast == 0.0
