import json

import pytest

from hrp_pipeline.config import ConfigError
from hrp_pipeline.ingest.sources import list_ego4d, list_video_dir


def test_video_dir_lists_one_clip_per_video_recursively(tmp_path):
    for name in ["b.mp4", "a.avi", "sub/c.MOV", "sub/a.mp4", "notes.txt"]:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"")
    specs, rejects = list_video_dir(tmp_path)
    assert rejects == []
    assert [s.clip_id for s in specs] == ["a", "b", "sub/a", "sub/c"]
    assert all(s.start_sec == 0 and s.end_sec is None and s.source == "video_dir" for s in specs)


def test_video_dir_csv_rows_and_bad_rows(tmp_path):
    csv = tmp_path / "clips.csv"
    csv.write_text(
        "video,start_sec,end_sec,clip_id\n"
        "v.mp4,0,2.5,first\n"
        "v.mp4,1,oops,\n"
        "v.mp4,3,4,first\n"
        "other.mp4,1,2,\n"
    )
    specs, rejects = list_video_dir(tmp_path, csv)
    assert [(s.clip_id, s.start_sec, s.end_sec) for s in specs] == [("first", 0, 2.5), ("other_1000_2000", 1, 2)]
    assert specs[1].video_path == tmp_path / "other.mp4"
    assert [r.reason for r in rejects] == ["bad_annotation", "bad_annotation"]
    assert "clips.csv:3" in rejects[0].detail and "duplicate" in rejects[1].detail


def test_video_dir_errors_name_the_path(tmp_path):
    with pytest.raises(ConfigError, match="not a directory"):
        list_video_dir(tmp_path / "nope")
    (tmp_path / "bad.csv").write_text("file,start\n")
    with pytest.raises(ConfigError, match="bad.csv must have a header"):
        list_video_dir(tmp_path, tmp_path / "bad.csv")


def fho_json(videos):
    return {"version": "2", "date": "2022", "videos": videos}


def test_ego4d_uses_narrated_action_intervals_and_filters_flagged_ones(tmp_path):
    actions = [
        {"uid": "a1", "start_sec": 1.0, "end_sec": 4.0, "is_rejected": False, "is_valid_action": True,
         "narration_text": "#C C picks a cup"},
        {"uid": "a2", "start_sec": 5.0, "end_sec": 6.0, "is_rejected": True, "is_valid_action": True},
        {"uid": "a3", "start_sec": 7.0, "end_sec": 9.0, "is_rejected": False, "is_valid_action": False},
        {"uid": "a4", "is_rejected": False, "is_valid_action": True},
    ]
    data = fho_json([
        {"video_uid": "vid-1", "annotated_intervals": [
            {"clip_uid": "c1", "start_sec": 0, "end_sec": 10, "narrated_actions": actions[:2]},
            {"clip_uid": "c2", "start_sec": 10, "end_sec": 20, "narrated_actions": actions[2:]},
        ]},
        {"video_uid": "vid-2", "annotated_intervals": [{"narrated_actions": [
            {"start_sec": 0.5, "end_sec": 2.0, "is_rejected": False, "is_valid_action": True}]}]},
    ])
    ann = tmp_path / "v2" / "annotations" / "fho_main.json"
    ann.parent.mkdir(parents=True)
    ann.write_text(json.dumps(data))
    specs, rejects, filtered = list_ego4d(tmp_path)
    assert [(s.clip_id, s.start_sec, s.end_sec) for s in specs] == [("a1", 1.0, 4.0), ("vid-2_0000", 0.5, 2.0)]
    assert specs[0].video_path == tmp_path / "v2" / "full_scale" / "vid-1.mp4"
    assert filtered == 2
    assert [(r.clip_id, r.reason) for r in rejects] == [("a4", "bad_annotation")]


def test_ego4d_bad_annotation_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        list_ego4d(tmp_path)
    bad = tmp_path / "fho.json"
    bad.write_text(json.dumps({"clips": []}))
    with pytest.raises(ConfigError, match="not an Ego4D FHO annotation file"):
        list_ego4d(tmp_path, bad)
