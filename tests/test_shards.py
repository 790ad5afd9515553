"""Shards of the per-clip stages through the CLI: N shards + ``--merge`` write exactly what one run writes.

Every output file (frames, manifest, rejects, ground truth, detections, label shards, the per-clip
table, summaries and metrics) is compared byte for byte with an unsharded run of the same params.
"""

import shutil
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from hrp_pipeline import contract, load_clips, read_rejects
from hrp_pipeline.data import read_detections
from hrp_pipeline.shards import ShardError, check_partition
from stages.cli import app
from tests.conftest import REPO
from tests.helpers import write_reject_videos

runner = CliRunner()


def run(*args) -> str:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result.output


def fails(*args) -> str:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 1, result.output
    return result.output


def files(*roots: Path) -> dict[str, bytes]:
    """Every file under ``roots`` (or the file itself), by path relative to its root's parent."""
    out = {}
    for root in roots:
        paths = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        out.update({str(p.relative_to(root.parent)): p.read_bytes() for p in paths})
    return out


def stage_args(root: Path) -> dict[str, list]:
    """Each stage's arguments as dvc.yaml passes them, with the outputs under ``root``."""
    return {
        "ingest": ["--out", root / "clips"],
        "detect": ["--clips", root / "clips", "--out", root / "dets", "--metrics", root / "detect.json"],
        "extract": ["--clips", root / "clips", "--detections", root / "dets", "--out", root / "labels",
                    "--metrics", root / "labels.json", "--qa", root / "labels_qa.json"],
    }


OUTPUTS = {"ingest": ["clips"], "detect": ["dets", "detect.json"], "extract": ["labels", "labels.json", "labels_qa.json"]}


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """ingest -> detect -> extract once unsharded and once in 2 shards per stage, each merged before
    the next stage reads it (realistic world: photo tables, every skin band, codec artefacts)."""
    root = tmp_path_factory.mktemp("shards")
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["future_offset"] = 15
    params["ingest"]["synthetic"].update(n_clips=5, frames_per_clip=40)
    params["detect"].update(workers=1, cache_dir=str(root / "cache"))
    params["extract"].update(workers=1, rows_per_shard=50)  # more than one label shard file
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    single, sharded = stage_args(root / "single"), stage_args(root / "sharded")
    outputs = {}
    for stage in ("ingest", "detect", "extract"):
        run(stage, "--params", root / "params.yaml", *single[stage])
        outputs[stage] = [run(stage, "--params", root / "params.yaml", *sharded[stage], "--shard-index", i,
                              "--num-shards", 2) for i in (0, 1)]
        outputs[stage].append(run(stage, "--params", root / "params.yaml", *sharded[stage], "--merge",
                                  "--num-shards", 2))
    return root, outputs


@pytest.mark.slow  # the pipeline fixture: 15-40 s
@pytest.mark.parametrize("stage", ["ingest", "detect", "extract"])
def test_two_shards_and_the_merge_write_exactly_the_single_run(pipeline, stage):
    root, outputs = pipeline
    single = files(*(root / "single" / name for name in OUTPUTS[stage]))
    merged = files(*(root / "sharded" / name for name in OUTPUTS[stage]))
    assert sorted(merged) == sorted(single)  # the parts and their records are gone
    assert [name for name in single if merged[name] != single[name]] == []
    assert len(single) >= {"ingest": 8, "detect": 3, "extract": 6}[stage]


@pytest.mark.slow
def test_the_shards_split_the_clips_and_the_merge_has_them_all(pipeline):
    root, outputs = pipeline
    assert "kept 3 clips, 120 frames" in outputs["ingest"][0] and "kept 2 clips, 80 frames" in outputs["ingest"][1]
    assert "kept 5 clips, 200 frames" in outputs["ingest"][2]
    assert "detect (classical): 3 clips" in outputs["detect"][0] and "detect (classical): 5 clips" in outputs["detect"][2]
    assert "from 2 clips (80 frames)" in outputs["extract"][1] and "quality vs ground truth" in outputs["extract"][2]
    labels = sorted((root / "sharded" / "labels").glob("shard-*.parquet"))
    assert len(labels) >= 2  # rows_per_shard 50: the merge cut the rows into files as the single run did


@pytest.fixture
def shard_project(write_params, tmp_path):
    params = write_params({"synthetic": {"n_clips": 3, "frames_per_clip": 24, "style": "procedural"}},
                          future_offset=10)
    return tmp_path, params


def test_merge_names_missing_stale_and_inconsistent_parts(shard_project, write_params):
    root, params = shard_project
    out = root / "clips"

    def ingest(params, *extra):
        return params, "--out", out, *extra

    assert "ingest (synthetic): kept 2 clips" in run("ingest", "--params", *ingest(params, "--shard-index", 0,
                                                                                  "--num-shards", 2))
    message = fails("ingest", "--params", *ingest(params, "--merge", "--num-shards", 2))
    assert "lacks ingest shard(s) 1 of 2" in message and not (out / "manifest.parquet").exists()

    (root / "other").mkdir(), (root / "four").mkdir()
    other = write_params({"synthetic": {"n_clips": 3, "frames_per_clip": 24, "style": "realistic"}},
                         future_offset=10, folder=root / "other")
    run("ingest", "--params", *ingest(other, "--shard-index", 1, "--num-shards", 2))
    assert "ingest shard(s) 1 in" in fails("ingest", "--params", *ingest(params, "--merge", "--num-shards", 2))
    assert "ingest shard(s) 0, 1 in" in fails("ingest", "--params", *ingest(
        write_params({"synthetic": {"n_clips": 4, "frames_per_clip": 24}}, future_offset=10, folder=root / "four"),
        "--merge", "--num-shards", 2))  # the merge's own params differ from both shards'

    run("ingest", "--params", *ingest(params, "--shard-index", 1, "--num-shards", 2))
    run("ingest", "--params", *ingest(params, "--shard-index", 2, "--num-shards", 3))  # a stale part of another N
    assert "holds ingest parts of 3 shards" in fails("ingest", "--params", *ingest(params, "--merge", "--num-shards", 2))
    for path in out.glob("*-of-00003*"):
        path.unlink() if path.is_file() else shutil.rmtree(path)
    assert "kept 3 clips, 72 frames" in run("ingest", "--params", *ingest(params, "--merge", "--num-shards", 2))
    assert not list(out.glob("*shard*"))

    assert "need 0 <= shard_index < num_shards" in fails("ingest", "--params", *ingest(params, "--shard-index", 2,
                                                                                       "--num-shards", 2))
    assert "merging needs --num-shards >= 2" in fails("detect", "--params", params, "--clips", out, "--out",
                                                      root / "dets", "--merge")


def test_a_clip_in_two_parts_or_in_none_is_refused():
    check_partition([["a", "c"], ["b"]], ["a", "b", "c"])
    with pytest.raises(ShardError, match="'b' is in shards 0 and 1: duplicate parts"):
        check_partition([["a", "b"], ["b", "c"]], ["a", "b", "c"])
    with pytest.raises(ShardError, match=r"missing \['c'\], unknown \['x'\]"):
        check_partition([["a", "x"], ["b"]], ["a", "b", "c"])


@pytest.mark.slow
def test_extract_merge_refuses_parts_made_from_other_detections(pipeline, tmp_path):
    root, _ = pipeline
    args = stage_args(root / "single")["extract"]
    args[args.index("--out") + 1] = tmp_path / "labels"
    for i in (0, 1):
        run("extract", "--params", root / "params.yaml", *args, "--shard-index", i, "--num-shards", 2)
    dets = tmp_path / "dets"
    dets.mkdir()
    table = read_detections(root / "single" / "dets").iloc[:-1]  # one detection fewer
    contract.write_table(dets / "detections.parquet", "detections",
                         {name: [v.tolist() if hasattr(v, "tolist") else v for v in table[name]] for name in table})
    args[args.index("--detections") + 1] = dets
    message = fails("extract", "--params", root / "params.yaml", *args, "--merge", "--num-shards", 2)
    assert "extract shard(s) 0, 1 in" in message and "other inputs or params than this merge's" in message
    assert not (tmp_path / "labels" / "summary.json").exists()


def test_ingest_shards_keep_the_single_runs_rejects_order_and_collisions(write_video, write_params, tmp_path):
    """A synthetic + video_dir mix with every kind of reject (listing, decoding, too short, an id
    that another source already gave) in 3 shards: the same rejects in the same order, the same bytes."""
    write_reject_videos(write_video, tmp_path / "videos", (
        "good.avi,0,4,good-all\n"
        "gone.mp4,0,1,gone\n"
        "good.avi,1,3.5,synth-00001\n"
        "junk.mp4,0,1,junk\n"
        "good.avi,2,2,zero\n"
        "short.mp4,0,1.5,short\n"
        "good.avi,0,x,bad-row\n"
        "cut.avi,0,4,cut\n"
        "good.avi,0.5,3,good-late\n"
    ))
    params = write_params({
        "sources": [{"source": "synthetic", "share": 0.25}, {"source": "video_dir", "share": 0.75}], "mix_clips": 12,
        "synthetic": {"frames_per_clip": 24, "style": "procedural"}, "fps": 10, "frame_size": [32, 48], "workers": 1,
        "video_dir": {"path": "videos", "clips_csv": "videos/clips.csv"}}, future_offset=20)
    single, sharded = tmp_path / "single" / "clips", tmp_path / "sharded" / "clips"
    run("ingest", "--params", params, "--out", single)
    for i in range(3):
        run("ingest", "--params", params, "--out", sharded, "--shard-index", i, "--num-shards", 3)
    run("ingest", "--params", params, "--out", sharded, "--merge", "--num-shards", 3)
    expected, merged = files(single), files(sharded)
    assert sorted(merged) == sorted(expected)
    assert [name for name in expected if merged[name] != expected[name]] == []
    rejects = read_rejects(sharded)
    assert set(rejects.reason) == {"missing_file", "bad_annotation", "unreadable", "too_short", "truncated", "empty"}
    assert "already came from another source" in rejects.set_index("clip_id").loc["synth-00001"].detail
    assert list(load_clips(sharded).manifest.clip_id) == ["synth-00000", "synth-00001", "synth-00002", "good-all",
                                                         "good-late"]


def test_ingest_shards_with_a_lossy_codec_compress_once_as_the_single_run(write_params, tmp_path):
    """JPEG frames: the parts keep their frames lossless and the merge compresses them once, so
    the store and the content hashes (of the frames as read back) are the single run's."""
    params = write_params({"synthetic": {"n_clips": 3, "frames_per_clip": 24}, "frame_size": [48, 64],
                           "frame_codec": "jpeg", "frame_quality": 80}, future_offset=10)
    single, sharded = tmp_path / "single" / "clips", tmp_path / "sharded" / "clips"
    run("ingest", "--params", params, "--out", single)
    for i in (0, 1):
        run("ingest", "--params", params, "--out", sharded, "--shard-index", i, "--num-shards", 2)
    run("ingest", "--params", params, "--out", sharded, "--merge", "--num-shards", 2)
    expected, merged = files(single), files(sharded)
    assert sorted(merged) == sorted(expected) and [n for n in expected if merged[n] != expected[n]] == []
    assert "imagecodecs_jpeg" in (single / "frames.zarr" / "zarr.json").read_text()
