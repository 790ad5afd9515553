import cv2
import numpy as np
from typer.testing import CliRunner

from hrp_pipeline import load_clips
from hrp_pipeline.viz import HAND, OBJECT, WRIST, contact_sheet
from stages.cli import app


def colour_pixels(image, colour):
    return int(np.all(image == np.array(colour, np.uint8), axis=-1).sum())


def test_show_clips_draws_the_ground_truth(write_params, tmp_path):
    runner = CliRunner()
    params = write_params({"synthetic": {"n_clips": 2, "frames_per_clip": 32}, "frame_size": [64, 64]})
    assert runner.invoke(app, ["ingest", "--params", str(params), "--out", str(tmp_path / "clips")]).exit_code == 0
    out = tmp_path / "sheet.png"
    result = runner.invoke(app, ["show-clips", "--clips", str(tmp_path / "clips"), "--out", str(out),
                                 "--n-clips", "2", "--frames-per-clip", "3", "--scale", "2"])
    assert result.exit_code == 0, result.output
    image = cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2RGB)
    # Two rows of three 128 px tiles (plus 1 px borders), under an 18 px legend.
    assert image.shape == (18 + 2 * 130, 3 * 130, 3)
    sheet = contact_sheet(tmp_path / "clips", n_clips=2, frames_per_clip=3, scale=2)
    np.testing.assert_array_equal(sheet, image)
    tiles = sheet[18:]
    assert colour_pixels(tiles, HAND) > 100 and colour_pixels(tiles, OBJECT) > 100
    assert colour_pixels(tiles, WRIST) > 10
    # The hand box is drawn where the ground truth says: check the first tile's top-left corner.
    truth = load_clips(tmp_path / "clips").ground_truth().iloc[0]
    x1, y1 = (int(round(v * 2)) for v in truth.hand_box[:2])
    tile = tiles[1:129, 1:129]
    assert np.all(tile[min(y1, 127), min(x1, 127)] == HAND)


def test_show_clips_draws_detections_too(write_params, tmp_path):
    from hrp_pipeline.viz import DETECTED_HAND

    runner = CliRunner()
    params = write_params({"synthetic": {"n_clips": 1, "frames_per_clip": 32, "style": "procedural"}}, detect={"workers": 1})
    assert runner.invoke(app, ["ingest", "--params", str(params), "--out", str(tmp_path / "clips")]).exit_code == 0
    result = runner.invoke(app, ["detect", "--params", str(params), "--clips", str(tmp_path / "clips"),
                                 "--out", str(tmp_path / "dets"), "--metrics", str(tmp_path / "m.json")])
    assert result.exit_code == 0, result.output
    plain = contact_sheet(tmp_path / "clips", n_clips=1, frames_per_clip=2)
    drawn = contact_sheet(tmp_path / "clips", n_clips=1, frames_per_clip=2, detections_dir=tmp_path / "dets")
    assert colour_pixels(plain[18:], DETECTED_HAND) == 0 and colour_pixels(drawn[18:], DETECTED_HAND) > 100


def test_label_sheet_on_labels_written_here(write_params, tmp_path):
    from hrp_pipeline.viz import CONTACT

    runner = CliRunner()
    # The procedural world: every label kind is drawn (the classical detector finds no objects on
    # the realistic world's photo tables).
    params = write_params({"synthetic": {"n_clips": 2, "frames_per_clip": 40, "style": "procedural"}},
                          future_offset=10, detect={"workers": 1, "cache_dir": str(tmp_path / "cache")})
    for stage, args in (("ingest", ["--out", tmp_path / "clips"]),
                        ("detect", ["--clips", tmp_path / "clips", "--out", tmp_path / "dets", "--metrics",
                                    tmp_path / "d.json"]),
                        ("extract", ["--clips", tmp_path / "clips", "--detections", tmp_path / "dets", "--out",
                                     tmp_path / "labels", "--metrics", tmp_path / "l.json", "--qa", tmp_path / "q.json"]),
                        ("show-labels", ["--labels", tmp_path / "labels", "--clips", tmp_path / "clips", "--out",
                                         tmp_path / "labels.png", "--n", "4", "--columns", "2"])):
        result = runner.invoke(app, [stage, *(["--params", str(params)] if stage != "show-labels" else []),
                                     *map(str, args)])
        assert result.exit_code == 0, result.output
    image = cv2.cvtColor(cv2.imread(str(tmp_path / "labels.png")), cv2.COLOR_BGR2RGB)
    assert image.shape == (18 + 2 * 258, 2 * 258, 3)
    assert colour_pixels(image[18:], CONTACT) > 20 and colour_pixels(image[18:], WRIST) > 20
    assert colour_pixels(image[18:], OBJECT) > 100
    # The worst clips, one row each, captioned with their homography share and hand coverage.
    result = runner.invoke(app, ["show-labels", "--labels", str(tmp_path / "labels"), "--clips", str(tmp_path / "clips"),
                                 "--out", str(tmp_path / "worst.png"), "--worst", "2", "--columns", "3"])
    assert result.exit_code == 0, result.output
    worst = cv2.imread(str(tmp_path / "worst.png"))
    assert worst.shape == (18 + 2 * 258, 3 * 258, 3)
