import numpy as np
import pytest

from hrp_pipeline.ingest.video import ClipRejected, decode_interval
from tests.helpers import truncate


def brightness(frames: np.ndarray) -> np.ndarray:
    # Frame i of the test videos has grey level (3 i) % 200 + 20 away from its thin red bar.
    return np.median(frames, axis=(1, 2, 3))


@pytest.mark.parametrize("suffix", [".avi", ".mp4"])
def test_whole_video_is_sampled_at_the_target_rate(write_video, tmp_path, suffix):
    path = write_video(tmp_path / f"v{suffix}", n_frames=60, fps=30)
    frames, start, end = decode_interval(path, 0.0, None, fps=10, frame_size=(64, 96))
    assert frames.shape == (20, 64, 96, 3) and frames.dtype == np.uint8
    assert (start, end) == (0.0, pytest.approx(2.0))
    expected = (3 * np.arange(0, 60, 3)) % 200 + 20  # every third source frame
    np.testing.assert_allclose(brightness(frames), expected, atol=4)


def test_interval_starts_at_the_right_frame_and_frames_are_resized(write_video, tmp_path):
    path = write_video(tmp_path / "v.avi", n_frames=90, fps=30)
    frames, start, end = decode_interval(path, 0.5, 1.5, fps=10, frame_size=(32, 48))
    assert frames.shape == (10, 32, 48, 3)
    assert (start, end) == (0.5, pytest.approx(1.5))
    expected = (3 * np.arange(15, 45, 3)) % 200 + 20
    np.testing.assert_allclose(brightness(frames), expected, atol=4)


def test_slower_source_is_not_duplicated(write_video, tmp_path):
    path = write_video(tmp_path / "v.avi", n_frames=20, fps=10)
    frames, _, _ = decode_interval(path, 0.0, None, fps=30, frame_size=(64, 96))
    assert len(frames) == 20


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda d, w: d / "absent.mp4", "missing_file"),
        (lambda d, w: _junk(d / "junk.mp4"), "unreadable"),
        (lambda d, w: truncate(w(d / "cut.mp4", n_frames=60)), "unreadable"),  # moov atom lost
        (lambda d, w: truncate(w(d / "cut.avi", n_frames=60)), "truncated"),  # decodes ~half
    ],
)
def test_bad_files_are_rejected_with_a_reason(write_video, tmp_path, make, reason):
    path = make(tmp_path, write_video)
    with pytest.raises(ClipRejected) as err:
        decode_interval(path, 0.0, None, fps=10, frame_size=(64, 96))
    assert err.value.reason == reason
    assert str(path) in err.value.detail


def test_empty_interval_and_interval_past_the_end(write_video, tmp_path):
    path = write_video(tmp_path / "v.avi", n_frames=30, fps=30)
    with pytest.raises(ClipRejected, match="empty"):
        decode_interval(path, 0.5, 0.5, fps=10, frame_size=(64, 96))
    with pytest.raises(ClipRejected) as err:
        decode_interval(path, 0.5, 3.0, fps=10, frame_size=(64, 96))
    assert err.value.reason == "truncated"
    with pytest.raises(ClipRejected) as err:
        decode_interval(path, 5.0, 6.0, fps=10, frame_size=(64, 96))
    assert err.value.reason == "truncated"


def _junk(path):
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    return path
