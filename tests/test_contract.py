import numpy as np
import pyarrow.parquet as pq
import pytest
import zarr

from hrp_pipeline import contract


def rejects_columns(n=2):
    return {
        "clip_id": [f"c{i}" for i in range(n)],
        "source": ["video_dir"] * n,
        "video_path": ["/v.mp4"] * n,
        "start_sec": [0.0] * n,
        "end_sec": [1.0] * n,
        "reason": ["unreadable"] * n,
        "detail": ["boom"] * n,
    }


def test_tables_round_trip_with_their_version(tmp_path):
    path = tmp_path / "rejects.parquet"
    contract.write_table(path, "rejects", rejects_columns())
    meta = pq.read_schema(path).metadata
    assert meta[contract.VERSION_KEY.encode()] == str(contract.SCHEMA_VERSION).encode()
    table = contract.read_table(path, "rejects")
    assert table.column("clip_id").to_pylist() == ["c0", "c1"]
    assert table.schema.field("start_sec").type == contract.REJECTS_SCHEMA.field("start_sec").type
    assert not list(tmp_path.glob(".*tmp*")), "atomic write leaves no temp file"


def test_reading_a_foreign_or_other_version_table_fails_clearly(tmp_path):
    path = tmp_path / "t.parquet"
    contract.write_table(path, "rejects", rejects_columns())
    with pytest.raises(contract.SchemaVersionError, match="holds a 'rejects' table, expected 'manifest'"):
        contract.read_table(path, "manifest")
    table = pq.read_table(path)
    pq.write_table(table.replace_schema_metadata(None), path)
    with pytest.raises(contract.SchemaVersionError, match="not written by hrp-pipeline"):
        contract.read_table(path, "rejects")
    with pytest.raises(FileNotFoundError, match="dvc repro"):
        contract.read_table(tmp_path / "absent.parquet", "rejects")


def test_writing_requires_every_schema_column(tmp_path):
    columns = rejects_columns()
    del columns["detail"]
    with pytest.raises(KeyError):
        contract.write_table(tmp_path / "x.parquet", "rejects", columns)


def test_frame_store_appends_clips_across_shards_and_reads_back(tmp_path):
    rng = np.random.default_rng(0)
    clips = [rng.integers(0, 256, (n, 8, 12, 3), dtype=np.uint8) for n in (10, 70, 5, 64)]
    writer = contract.FrameStoreWriter(tmp_path / "frames.zarr", 8, 12)
    offsets = [writer.append(c) for c in clips]
    writer.close()
    assert offsets == [0, 10, 80, 85]
    frames = contract.open_frames(tmp_path / "frames.zarr")
    assert frames.shape == (149, 8, 12, 3)
    assert frames.chunks == (1, 8, 12, 3) and frames.shards == (contract.FRAMES_PER_SHARD, 8, 12, 3)
    np.testing.assert_array_equal(frames[:], np.concatenate(clips))
    np.testing.assert_array_equal(frames[100], clips[3][15])
    with pytest.raises(ValueError, match="must be uint8"):
        writer.append(np.zeros((2, 8, 12, 3), np.float32))


def test_frame_store_version_is_checked(tmp_path):
    writer = contract.FrameStoreWriter(tmp_path / "frames.zarr", 4, 4)
    writer.append(np.zeros((3, 4, 4, 3), np.uint8))
    writer.close()
    zarr.open_array(str(tmp_path / "frames.zarr"), mode="r+").attrs[contract.VERSION_KEY] = 0
    with pytest.raises(contract.SchemaVersionError, match="schema version 0"):
        contract.open_frames(tmp_path / "frames.zarr")


def test_atomic_directory_leaves_nothing_on_failure(tmp_path):
    final = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with contract.atomic_directory(final) as tmp:
            (tmp / "half.txt").write_text("x")
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []
    final.mkdir()
    (final / "old.txt").write_text("old")
    with contract.atomic_directory(final) as tmp:
        (tmp / "new.txt").write_text("new")
    assert [p.name for p in final.iterdir()] == ["new.txt"]
