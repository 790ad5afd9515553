import numpy as np
import pytest

from hrp_pipeline.extract.contacts import canonical_order, contact_means, contact_points, gmm_means


def test_gmm_means_recover_well_separated_clusters_in_canonical_order():
    rng = np.random.default_rng(0)
    centres = np.array([[80, 10], [25, 50], [45, 45], [10, 10], [60, 70]], float)
    points = np.concatenate([c + rng.normal(0, 0.7, (40, 2)) for c in centres])
    means = contact_means(points, modes=5, seed=0)
    expected = centres[np.lexsort((centres[:, 1], centres[:, 0]))]  # by x, then y
    np.testing.assert_allclose(means, expected, atol=0.5)


@pytest.mark.parametrize("modes", [2, 5])
def test_gmm_means_are_scikit_learns_to_rounding(modes):
    """The hand-written EM is scikit-learn's GaussianMixture step for step: on contact-like point
    sets (pixel coordinates and projected ones, tight and spread, seeds 0-6) the means agree to
    float64 rounding, so the float32 labels are the same."""
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture

    rng = np.random.default_rng(modes)
    for trial in range(24):
        points = rng.normal(0, rng.uniform(1, 20), (int(rng.integers(10, 200)), 2)) + rng.uniform(0, 128, 2)
        if trial % 2:
            points = np.round(points)
        if len(np.unique(points, axis=0)) < modes:
            continue
        reference = GaussianMixture(modes, covariance_type="full", reg_covar=1e-3, max_iter=100,
                                    random_state=trial % 7)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            reference.fit(points)
        means = gmm_means(points, modes, trial % 7)
        np.testing.assert_allclose(means, reference.means_, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(means.astype(np.float32), reference.means_.astype(np.float32))


def test_too_few_distinct_points_give_no_label():
    assert contact_means(np.array([[1.0, 1.0]] * 50), modes=5) is None
    assert contact_means(np.empty((0, 2)), modes=5) is None


def test_gmm_is_deterministic():
    rng = np.random.default_rng(1)
    points = rng.uniform(0, 50, (60, 2))
    np.testing.assert_array_equal(contact_means(points, seed=3), contact_means(points, seed=3))


def test_canonical_order_sorts_by_x_then_y():
    m = np.array([[2, 5], [1, 9], [2, 1], [0, 0]])
    np.testing.assert_array_equal(canonical_order(m), [[0, 0], [1, 9], [2, 1], [2, 5]])


def skin_frame():
    """A 60x60 bluish frame with a skin-coloured rectangle (the hand) at x 10..39, y 20..49."""
    frame = np.zeros((60, 60, 3), np.uint8)
    frame[...] = (60, 80, 140)
    frame[20:50, 10:40] = (220, 160, 130)
    return frame


def test_contact_points_are_the_hand_outline_inside_both_boxes():
    frame = skin_frame()
    points = contact_points(frame, hand_box=(8, 18, 41, 51), object_box=(30, 0, 59, 59))
    assert len(points) > 10
    # Inside hand box ∩ object box (x >= 30) and on the outline of the skin rectangle.
    assert points[:, 0].min() >= 30
    on_outline = (points[:, 0] == 39) | (points[:, 1] == 20) | (points[:, 1] == 49)
    assert on_outline.all()


def test_contact_points_fall_back_to_skin_pixels_and_handle_no_overlap():
    frame = skin_frame()
    # A thin intersection strip x 20..21 crosses only 4 outline pixels: fall back to the skin inside.
    points = contact_points(frame, hand_box=(8, 18, 41, 51), object_box=(20, 0, 21, 59), min_points=10)
    assert len(points) == 2 * 30 and set(points[:, 0]) == {20, 21}
    assert contact_points(frame, hand_box=(8, 18, 41, 51), object_box=(45, 0, 59, 59)).shape == (0, 2)


@pytest.mark.parametrize("modes", [1, 3, 5])
def test_number_of_means_follows_modes(modes):
    rng = np.random.default_rng(2)
    assert contact_means(rng.uniform(0, 10, (30, 2)), modes=modes).shape == (modes, 2)
