import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hrp_pipeline.extract.smoothing import contiguous_runs, smooth_contact, smooth_track


def test_runs_split_at_gaps():
    assert contiguous_runs(np.array([0, 1, 2, 5, 6, 9])) == [slice(0, 3), slice(3, 5), slice(5, 6)]
    assert contiguous_runs(np.array([], int)) == []
    with pytest.raises(ValueError, match="strictly increasing"):
        contiguous_runs(np.array([0, 2, 1]))


def test_quadratic_tracks_pass_through_unchanged():
    # Savitzky-Golay with polyorder 2 reproduces any quadratic exactly, including at the ends.
    frames = np.arange(20)
    values = np.stack([0.5 * frames**2 - 3 * frames + 1, 2.0 * frames], axis=1)
    np.testing.assert_allclose(smooth_track(frames, values, 7, 2), values, atol=1e-9)


def test_noise_spike_is_damped_by_the_known_coefficient():
    # Window 7, order 2: the centre coefficient is 7/21, so a unit spike on zeros becomes 1/3.
    frames = np.arange(21)
    values = np.zeros(21)
    values[10] = 1.0
    out = smooth_track(frames, values, 7, 2)
    assert out[10] == pytest.approx(7 / 21)
    assert out[9] == pytest.approx(6 / 21) and out[7] == pytest.approx(-2 / 21)


def test_gaps_are_not_smoothed_across_and_short_runs_are_kept():
    frames = np.array([0, 1, 2, 3, 4, 5, 6, 20, 21])
    values = np.array([0, 0, 0, 0, 0, 0, 0, 100, 50], float)
    out = smooth_track(frames, values, 7, 2)
    np.testing.assert_allclose(out[:7], 0, atol=1e-12)  # the 100 after the gap does not leak back
    np.testing.assert_array_equal(out[7:], [100, 50])  # 2 frames: too short for order 2


def test_contact_flicker_is_removed_and_the_step_stays_put():
    frames = np.arange(30)
    contact = np.zeros(30, bool)
    contact[15:] = True
    contact[6] = True  # flicker on
    contact[22] = False  # flicker off
    smoothed = smooth_contact(frames, contact, 7, 2)
    expected = np.zeros(30, bool)
    expected[15:] = True
    np.testing.assert_array_equal(smoothed, expected)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=40), st.sampled_from([3, 5, 7, 9]))
def test_smoothing_is_finite_and_keeps_length(values, window):
    frames = np.arange(len(values))
    out = smooth_track(frames, np.array(values), window, 2)
    assert out.shape == (len(values),) and np.all(np.isfinite(out))


def test_track_outliers_drop_a_one_frame_jump_and_nothing_else():
    from hrp_pipeline.extract.smoothing import track_outliers

    frames = np.arange(20)
    values = np.stack([frames * 1.5, 40 + frames * 0.5], axis=1).astype(float)  # a steady reach
    values[7] += [25.0, -10.0]  # one wrong detection
    out = track_outliers(frames, values, max_deviation=6.0)
    assert out.tolist() == [t == 7 for t in frames]
    # Separate runs are judged on their own; runs of fewer than 3 samples never.
    assert not track_outliers(np.array([0, 1, 5, 6, 7]), np.array([[0, 0], [50, 50], [0, 0], [1, 1], [2, 2]]),
                              max_deviation=6.0).any()
