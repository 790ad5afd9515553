import json
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
import zarr

from hrp_pipeline import atomic, contract, zarr_stores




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
    writer = zarr_stores.FrameStoreWriter(tmp_path / "frames.zarr", 8, 12)
    offsets = [writer.append(c) for c in clips]
    writer.close()
    assert offsets == [0, 10, 80, 85]
    frames = zarr_stores.open_frames(tmp_path / "frames.zarr")
    assert frames.shape == (149, 8, 12, 3)
    assert frames.chunks == (1, 8, 12, 3) and frames.shards == (zarr_stores.FRAMES_PER_SHARD, 8, 12, 3)
    np.testing.assert_array_equal(frames[:], np.concatenate(clips))
    np.testing.assert_array_equal(frames[100], clips[3][15])
    with pytest.raises(ValueError, match="must be uint8"):
        writer.append(np.zeros((2, 8, 12, 3), np.float32))


def test_frame_store_version_is_checked(tmp_path):
    writer = zarr_stores.FrameStoreWriter(tmp_path / "frames.zarr", 4, 4)
    writer.append(np.zeros((3, 4, 4, 3), np.uint8))
    writer.close()
    zarr.open_array(str(tmp_path / "frames.zarr"), mode="r+").attrs[contract.VERSION_KEY] = 0
    with pytest.raises(contract.SchemaVersionError, match="schema version 0"):
        zarr_stores.open_frames(tmp_path / "frames.zarr")


def test_atomic_directory_leaves_nothing_on_failure(tmp_path):
    final = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with atomic.atomic_directory(final) as tmp:
            (tmp / "half.txt").write_text("x")
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []
    final.mkdir()
    (final / "old.txt").write_text("old")
    with atomic.atomic_directory(final) as tmp:
        (tmp / "new.txt").write_text("new")
    assert [p.name for p in final.iterdir()] == ["new.txt"]


def photo_frames(n=5, size=(48, 64)):
    """Real photo content (scikit-image's astronaut), shifted per frame: what JPEG is made for."""
    import cv2
    from skimage import data

    photo = cv2.resize(data.astronaut(), (size[1] * 2, size[0] * 2), interpolation=cv2.INTER_AREA)
    return np.stack([photo[i * 3 : i * 3 + size[0], i * 5 : i * 5 + size[1]] for i in range(n)])


def psnr(a, b):
    return 10 * np.log10(255.0**2 / np.mean((a.astype(np.float64) - b) ** 2))


def test_jpeg_frame_store_reads_back_what_stored_promises(tmp_path):
    frames = photo_frames()
    writer = zarr_stores.FrameStoreWriter(tmp_path / "frames.zarr", 48, 64, zarr_stores.FrameCodec("jpeg", 90))
    writer.append(frames[:2])
    writer.append(frames[2:])
    writer.close()
    read = zarr_stores.open_frames(tmp_path / "frames.zarr")
    assert read.shape == frames.shape and read.dtype == np.uint8 and read.chunks == (1, 48, 64, 3)
    back = read[:]
    np.testing.assert_array_equal(back, writer.stored(frames))  # the content hash sees what readers get
    assert not np.array_equal(back, frames)  # lossy
    assert 33 < psnr(frames, back) < 60
    codecs = json.loads((tmp_path / "frames.zarr" / "zarr.json").read_text())["codecs"][0]["configuration"]["codecs"]
    assert codecs == [{"name": "numcodecs.imagecodecs_jpeg", "configuration": {"level": 90, "subsampling": "444"}}]


def test_a_lower_quality_is_smaller_and_further_from_the_frames(tmp_path):
    frames = photo_frames(n=8, size=(96, 128))
    sizes, errors = {}, {}
    for name, quality in (("lossless", 95), ("jpeg", 95), ("jpeg", 60)):
        path = tmp_path / f"{name}-{quality}.zarr"
        writer = zarr_stores.FrameStoreWriter(path, 96, 128, zarr_stores.FrameCodec(name, quality))
        writer.append(frames)
        writer.close()
        sizes[name, quality] = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        errors[name, quality] = np.abs(zarr_stores.open_frames(path)[:].astype(int) - frames).mean()
    assert errors["lossless", 95] == 0
    assert sizes["lossless", 95] > 2 * sizes["jpeg", 95] > 2 * sizes["jpeg", 60]
    assert 0 < errors["jpeg", 95] < errors["jpeg", 60]


def test_plain_zarr_opens_a_jpeg_store_through_the_entry_point(tmp_path):
    writer = zarr_stores.FrameStoreWriter(tmp_path / "frames.zarr", 48, 64, zarr_stores.FrameCodec("jpeg", 80))
    frames = photo_frames()
    writer.append(frames)
    writer.close()
    np.save(tmp_path / "expected.npy", writer.stored(frames))
    script = ("import sys, numpy as np, zarr; a = zarr.open_array(sys.argv[1], mode='r'); "
              "np.testing.assert_array_equal(a[:], np.load(sys.argv[2])); print('ok')")
    result = subprocess.run([sys.executable, "-W", "error::UserWarning", "-c", script, str(tmp_path / "frames.zarr"),
                             str(tmp_path / "expected.npy")], capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr


@pytest.mark.parametrize(("name", "quality", "message"), [("png", 95, "one of lossless, jpeg"),
                                                          ("jpeg", 0, "1..100"), ("jpeg", 101, "1..100")])
def test_frame_codec_is_checked(name, quality, message):
    with pytest.raises(ValueError, match=message):
        zarr_stores.FrameCodec(name, quality)
