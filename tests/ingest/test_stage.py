"""The ingest stage end to end, through the CLI as dvc.yaml calls it."""

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from hrp_pipeline import contract, load_clips, read_ground_truth, read_rejects
from hrp_pipeline.ingest.pipeline import content_hash
from stages.cli import app
from tests.helpers import write_reject_videos

runner = CliRunner()
SMALL_SYNTHETIC = {"n_clips": 3, "frames_per_clip": 36}


def ingest(params, out):
    return runner.invoke(app, ["ingest", "--params", str(params), "--out", str(out)])


def test_synthetic_source(write_params, tmp_path):
    params = write_params({"synthetic": SMALL_SYNTHETIC, "frame_size": [64, 80]})
    result = ingest(params, tmp_path / "clips")
    assert result.exit_code == 0, result.output
    assert "kept 3 clips, 108 frames" in result.output

    store = load_clips(tmp_path / "clips")
    m = store.manifest
    assert list(m.clip_id) == ["synth-00000", "synth-00001", "synth-00002"]
    assert list(m.frame_offset) == [0, 36, 72] and set(m.n_frames) == {36}
    assert set(m.source) == {"synthetic"} and m.video_path.isna().all()
    assert store.frame_array.shape == (108, 64, 80, 3) and store.frame_array.dtype == np.uint8
    assert store.frame_array.chunks == (1, 64, 80, 3)
    for clip_id, digest in zip(m.clip_id, m.content_hash):
        assert content_hash(store.frames(clip_id)) == digest
    np.testing.assert_array_equal(store.frame("synth-00001", 5), store.frame_array[41])

    truth = read_ground_truth(tmp_path / "clips")
    assert len(truth) == 108
    assert truth.groupby("clip_id").frame_index.max().tolist() == [35, 35, 35]
    first = truth.iloc[0]
    assert len(first.plane_to_frame) == 9 and len(first.hand_box) == 4 and len(first.wrist_xy) == 2

    summary = json.loads((tmp_path / "clips" / "summary.json").read_text())
    assert summary["n_clips"] == 3 and summary["n_rejected"] == 0
    assert summary[contract.VERSION_KEY] == contract.SCHEMA_VERSION


def test_synthetic_ingest_is_deterministic(write_params, tmp_path):
    params = write_params({"synthetic": {"n_clips": 2, "frames_per_clip": 32}})
    assert ingest(params, tmp_path / "a").exit_code == 0
    assert ingest(params, tmp_path / "b").exit_code == 0
    a, b = load_clips(tmp_path / "a").manifest, load_clips(tmp_path / "b").manifest
    assert list(a.content_hash) == list(b.content_hash)


def test_short_synthetic_clips_are_dropped_and_counted(write_params, tmp_path):
    params = write_params({"synthetic": {"n_clips": 2, "frames_per_clip": 30}}, future_offset=30)
    result = ingest(params, tmp_path / "clips")
    assert result.exit_code == 1
    assert "found no usable clip (2 rejected)" in result.output
    assert "needs more than 30" in result.output
    assert not (tmp_path / "clips").exists()
    assert not list(tmp_path.glob(".clips.tmp-*")), "a failed ingest must not leave its temp dir"


def test_video_dir_with_csv_and_rejects(write_video, write_params, tmp_path):
    write_reject_videos(write_video, tmp_path / "videos", (
        "good.avi,0,4,good-all\n"
        "good.avi,1,3.5,good-mid\n"
        "good.avi,2,2,zero\n"
        "short.mp4,0,1.5,short\n"
        "cut.avi,0,4,cut\n"
        "junk.mp4,0,1,junk\n"
        "gone.mp4,0,1,gone\n"
    ))
    params = write_params(
        {"source": "video_dir", "fps": 10, "frame_size": [32, 48],
         "video_dir": {"path": "videos", "clips_csv": "videos/clips.csv"}},
        future_offset=20,
    )
    result = ingest(params, tmp_path / "clips")
    assert result.exit_code == 0, result.output
    assert "kept 2 clips, 65 frames" in result.output
    assert "rejected 5 clips: empty 1, missing_file 1, too_short 1, truncated 1, unreadable 1" in result.output

    store = load_clips(tmp_path / "clips")
    m = store.manifest.set_index("clip_id")
    assert m.loc["good-all"].n_frames == 40 and m.loc["good-mid"].n_frames == 25
    assert m.loc["good-mid"].start_sec == 1.0 and m.loc["good-mid"].end_sec == pytest.approx(3.5)
    assert m.loc["good-mid"].frame_offset == 40 and m.loc["good-all"].fps == 10
    assert m.loc["good-all"].video_path.endswith("videos/good.avi")
    assert store.frame_array.shape == (65, 32, 48, 3)

    rejects = read_rejects(tmp_path / "clips").set_index("clip_id")
    assert rejects.reason.to_dict() == {
        "zero": "empty", "short": "too_short", "cut": "truncated", "junk": "unreadable", "gone": "missing_file",
    }
    assert "gone.mp4 does not exist" in rejects.loc["gone"].detail
    assert not (tmp_path / "clips" / "ground_truth.parquet").exists()


def test_decoding_workers_do_not_change_the_output(write_video, write_params, tmp_path):
    videos = tmp_path / "videos"
    for i in range(3):
        write_video(videos / f"v{i}.mp4", n_frames=60 + 15 * i, fps=30)
    (videos / "junk.mp4").write_bytes(b"\x00not a video" * 100)
    stores = {}
    for workers in (1, 2):
        params = write_params({"source": "video_dir", "fps": 10, "frame_size": [32, 48], "workers": workers,
                               "video_dir": {"path": "videos"}}, future_offset=5, folder=tmp_path)
        result = ingest(params, tmp_path / f"clips{workers}")
        assert result.exit_code == 0, result.output
        stores[workers] = load_clips(tmp_path / f"clips{workers}")
    one, two = stores[1], stores[2]
    assert len(one.manifest) == 3
    pd.testing.assert_frame_equal(one.manifest, two.manifest)  # content hashes included
    assert np.array_equal(one.frame_array[:], two.frame_array[:])
    pd.testing.assert_frame_equal(read_rejects(tmp_path / "clips1"), read_rejects(tmp_path / "clips2"))


def test_video_dir_one_clip_per_video(write_video, write_params, tmp_path):
    write_video(tmp_path / "vids" / "a.mp4", n_frames=100, fps=25)
    write_video(tmp_path / "vids" / "b" / "c.avi", n_frames=80, fps=20)
    params = write_params({"source": "video_dir", "fps": 10, "video_dir": {"path": str(tmp_path / "vids")}},
                          future_offset=10)
    result = ingest(params, tmp_path / "clips")
    assert result.exit_code == 0, result.output
    m = load_clips(tmp_path / "clips").manifest
    assert list(m.clip_id) == ["a", "b/c"] and list(m.n_frames) == [40, 40]
    assert list(m.end_sec) == pytest.approx([4.0, 4.0])


def test_ego4d_source(write_video, write_params, tmp_path):
    root = tmp_path / "ego4d"
    write_video(root / "v2" / "full_scale" / "vid-a.mp4", n_frames=150, fps=30)  # 5 s
    ann = root / "v2" / "annotations" / "fho_main.json"
    ann.parent.mkdir(parents=True)
    action = {"is_rejected": False, "is_valid_action": True, "narration_text": "#C C opens a drawer"}
    ann.write_text(json.dumps({"videos": [
        {"video_uid": "vid-a", "annotated_intervals": [{"clip_uid": "c", "start_sec": 0, "end_sec": 5,
         "narrated_actions": [
             {**action, "uid": "act-1", "start_sec": 0.5, "end_sec": 4.5},
             {**action, "uid": "act-2", "start_sec": 1.0, "end_sec": 4.0, "is_rejected": True},
         ]}]},
        {"video_uid": "vid-missing", "annotated_intervals": [{"narrated_actions": [
            {**action, "uid": "act-3", "start_sec": 0.0, "end_sec": 4.0}]}]},
    ]}))
    params = write_params({"source": "ego4d", "ego4d": {"root": "ego4d"}}, future_offset=30)
    result = ingest(params, tmp_path / "clips")
    assert result.exit_code == 0, result.output
    assert "filtered 1 Ego4D actions" in result.output
    m = load_clips(tmp_path / "clips").manifest
    assert list(m.clip_id) == ["act-1"] and list(m.n_frames) == [40]
    assert (m.start_sec[0], m.end_sec[0]) == (0.5, pytest.approx(4.5))
    rejects = read_rejects(tmp_path / "clips")
    assert list(zip(rejects.clip_id, rejects.reason)) == [("act-3", "missing_file")]


def test_nothing_usable_fails_clearly_and_writes_nothing(write_params, tmp_path):
    (tmp_path / "videos").mkdir()
    (tmp_path / "videos" / "junk.avi").write_bytes(b"garbage")
    params = write_params({"source": "video_dir", "video_dir": {"path": "videos"}})
    result = ingest(params, tmp_path / "clips")
    assert result.exit_code == 1
    assert "found no usable clip (1 rejected)" in result.output and "junk.avi" in result.output
    assert not (tmp_path / "clips").exists()


def test_config_errors_are_one_clear_line(write_params, tmp_path):
    result = ingest(write_params({"source": "youtube"}), tmp_path / "clips")
    assert result.exit_code == 1 and "source must be one of synthetic, sim_play, video_dir, ego4d" in result.output
    result = ingest(write_params({"fsp": 10}), tmp_path / "clips")
    assert result.exit_code == 1 and "unknown ingest key 'fsp' (did you mean 'fps'?)" in result.output
    result = ingest(write_params({"synthetic": {"n_clip": 2}}), tmp_path / "clips")
    assert result.exit_code == 1 and "unknown ingest.synthetic key 'n_clip' (did you mean 'n_clips'?)" in result.output
    result = ingest(write_params({"frame_size": [4096, 4096]}), tmp_path / "clips")
    assert result.exit_code == 1 and "frame_size sides must be at most 1024 px" in result.output
    assert "GB for 30 s at 10 fps per worker" in result.output and len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "clips").exists()


def test_readers_check_the_schema_version(write_params, tmp_path):
    assert ingest(write_params({"synthetic": {"n_clips": 1, "frames_per_clip": 32}}), tmp_path / "c").exit_code == 0
    manifest = tmp_path / "c" / "manifest.parquet"
    table = pq.read_table(manifest)
    pq.write_table(table.replace_schema_metadata({contract.VERSION_KEY: "999", contract.ARTIFACT_KEY: "manifest"}),
                   manifest)
    with pytest.raises(contract.SchemaVersionError, match=f"schema version 999, but this hrp-pipeline reads version {contract.SCHEMA_VERSION}"):
        load_clips(tmp_path / "c")
    result = runner.invoke(app, ["show-clips", "--clips", str(tmp_path / "c"), "--out", str(tmp_path / "x.png")])
    assert result.exit_code == 1 and "schema version 999" in result.output


def test_frame_codec_param_stores_jpeg_frames_and_hashes_what_is_stored(write_params, tmp_path):
    small = {"synthetic": {"n_clips": 1, "frames_per_clip": 32}, "frame_size": [64, 64]}
    assert ingest(write_params(small), tmp_path / "lossless").exit_code == 0
    result = ingest(write_params({**small, "frame_codec": "jpeg", "frame_quality": 90}), tmp_path / "jpeg")
    assert result.exit_code == 0, result.output
    lossless, jpeg = load_clips(tmp_path / "lossless"), load_clips(tmp_path / "jpeg")
    stored = jpeg.frames("synth-00000")
    assert content_hash(stored) == jpeg.manifest.content_hash[0] != lossless.manifest.content_hash[0]
    reference = lossless.frames("synth-00000").astype(np.int16)
    assert 0 < np.abs(stored - reference).mean() < 3  # grey levels
    result = ingest(write_params({**small, "frame_codec": "webp"}), tmp_path / "bad")
    assert result.exit_code == 1 and "frame codec must be one of lossless, jpeg" in result.output
