"""AffordanceDataset against a plain read of the same frames and label rows (real Zarr stores, real codecs)."""

import cv2
import numpy as np
import pandas as pd
import pytest
import torch
import torch.nn.functional as F
import zarr
from skimage import data

from hrp_pipeline import contract, zarr_stores

from hrp_pipeline.data import load_clips
from hrp_pipeline.pretrain import dataset as dataset_module
from hrp_pipeline.pretrain.dataset import AffordanceDataset, PrefetchedBatches, batch_source, read_frames, to_float
from hrp_pipeline.pretrain.run import FrameBatches
from hrp_pipeline.training import step_generator

N_CLIPS, N_FRAMES, H, W = 3, 40, 48, 64


def write_clips_and_labels(root, codec):
    """Three clips of a real photo moving across the frame, and label rows on some of their frames."""
    photo = cv2.resize(data.chelsea(), (W * 3, H * 3), interpolation=cv2.INTER_AREA)
    clips = [np.stack([photo[c * 9 + t : c * 9 + t + H, t * 2 : t * 2 + W] for t in range(N_FRAMES)])
             for c in range(N_CLIPS)]
    writer = zarr_stores.FrameStoreWriter(root / "clips" / "frames.zarr", H, W, codec)
    offsets = [writer.append(clip) for clip in clips]
    writer.close()
    clip_ids = [f"clip-{c}" for c in range(N_CLIPS)]
    contract.write_table(contract.ClipsLayout(root / "clips").manifest, "manifest", {
        "clip_id": clip_ids, "source": ["synthetic"] * N_CLIPS, "video_path": [None] * N_CLIPS,
        "start_sec": [0.0] * N_CLIPS, "end_sec": [4.0] * N_CLIPS, "fps": [10.0] * N_CLIPS,
        "n_frames": [N_FRAMES] * N_CLIPS, "frame_offset": offsets, "height": [H] * N_CLIPS, "width": [W] * N_CLIPS,
        "content_hash": ["x"] * N_CLIPS,
    })
    rng = np.random.default_rng(0)
    picks = [(c, t) for c in (2, 0, 1) for t in range(0, N_FRAMES, 3)]  # not in store order
    n = len(picks)
    (root / "labels").mkdir()
    columns = {
        "clip_id": [clip_ids[c] for c, _ in picks], "frame_index": np.array([t for _, t in picks], np.int32),
        "contact": rng.random((n, 10), dtype=np.float32).tolist(), "contact_mask": rng.random(n) < 0.5,
        "hand": rng.random((n, 2), dtype=np.float32).tolist(), "hand_mask": rng.random(n) < 0.5,
        "object": rng.random((n, 4), dtype=np.float32).tolist(), "object_mask": rng.random(n) < 0.5,
        **{f"{k}_inliers": np.full(n, 9, np.int32) for k in ("contact", "hand", "object")},
        "contact_frame": np.full(n, -1, np.int32), "hand_side": np.ones(n, np.int8),
    }
    half = n // 2  # two shards, as extract writes them
    for shard, part in enumerate((slice(0, half), slice(half, n))):
        contract.write_table(contract.LabelsLayout(root / "labels").shard(shard), "labels",
                             {k: v[part] for k, v in columns.items()})
    return pd.DataFrame(columns)


def reference_item(root, labels, i, size):
    """Item ``i`` the plain way: the manifest's offset, one zarr read, float, the policies' resize."""
    manifest = pd.read_parquet(root / "clips" / "manifest.parquet").set_index("clip_id")
    row = labels.iloc[i]
    frame = zarr.open_array(str(root / "clips" / "frames.zarr"), mode="r")[
        int(manifest.frame_offset[row.clip_id]) + int(row.frame_index)]
    image = torch.from_numpy(np.array(frame)).permute(2, 0, 1).float() / 255.0
    if size is not None:
        image = F.interpolate(image[None], size=(size, size), mode="bilinear", antialias=True, align_corners=False)[0]
    item = {"image": image}
    for name in ("contact", "hand", "object"):
        item[name] = torch.tensor(np.asarray(row[name]), dtype=torch.float32)
        item[f"{name}_mask"] = torch.tensor(float(row[f"{name}_mask"]))
    return item


def assert_items_equal(item, expected):
    assert set(item) == set(expected)
    for name, value in expected.items():
        assert item[name].dtype == value.dtype and item[name].shape == value.shape, name
        torch.testing.assert_close(item[name], value, rtol=0, atol=0, msg=name)


@pytest.fixture(params=[zarr_stores.LOSSLESS, zarr_stores.FrameCodec("jpeg", 90)], ids=["lossless", "jpeg"])
def store(request, tmp_path):
    return tmp_path, write_clips_and_labels(tmp_path, request.param)


@pytest.mark.parametrize("size", [None, 32])
def test_items_and_batches_are_the_plain_read(store, size):
    root, labels = store
    dataset = AffordanceDataset(root / "labels", root / "clips", image_size=size)
    assert len(dataset) == len(labels)
    for i in (0, 5, len(labels) - 1):
        assert_items_equal(dataset[i], reference_item(root, labels, i, size))
    indices = [7, 0, 7, 33, 12, 1]  # repeats and any order, as a random sampler draws them
    batch = dataset.batch(indices)
    for k, i in enumerate(indices):
        assert_items_equal({name: value[k] for name, value in batch.items()}, reference_item(root, labels, i, size))
    assert batch["image"].shape == (len(indices), 3, size or H, size or W)
    loaded = next(iter(torch.utils.data.DataLoader(dataset, batch_size=6)))  # through __getitems__
    torch.testing.assert_close(loaded, dataset.batch(list(range(6))), rtol=0, atol=0)


def test_the_loader_gives_every_item_once_per_epoch_in_whole_batches(store):
    root, labels = store
    dataset = AffordanceDataset(root / "labels", root / "clips", image_size=32)
    batches = list(dataset.loader(8, shuffle=True, generator=torch.Generator().manual_seed(3), pin_memory=False))
    assert [len(b["image"]) for b in batches] == [8] * (len(labels) // 8) + ([len(labels) % 8] if len(labels) % 8 else [])
    hands = torch.cat([b["hand"] for b in batches])
    everything = dataset.batch(list(range(len(dataset))))
    order = [int(torch.nonzero((everything["hand"] == h).all(dim=1))[0]) for h in hands]
    assert sorted(order) == list(range(len(dataset))) and order != list(range(len(dataset)))
    for b, start in zip(batches, range(0, len(order), 8)):
        torch.testing.assert_close(b, dataset.batch(order[start : start + 8]), rtol=0, atol=0)


def test_uint8_items_are_the_float_items_within_one_grey_level(store):
    root, labels = store
    for size in (None, 32):
        exact = AffordanceDataset(root / "labels", root / "clips", image_size=size).batch(list(range(10)))
        compact = AffordanceDataset(root / "labels", root / "clips", image_size=size, image_dtype="uint8").batch(
            list(range(10)))
        assert compact["image"].dtype == torch.uint8 and compact["image"].is_contiguous(memory_format=torch.channels_last)
        difference = (to_float(compact["image"]) - exact["image"]).abs().max().item()
        assert difference == 0 if size is None else difference <= 1 / 255 + 1e-6
        torch.testing.assert_close(compact["hand"], exact["hand"], rtol=0, atol=0)
    with pytest.raises(ValueError, match="image_dtype must be one of float32, uint8"):
        AffordanceDataset(root / "labels", root / "clips", image_dtype="float16")


def test_read_frames_is_indexing_the_store(store):
    root, _ = store
    frames = zarr_stores.open_frames(root / "clips" / "frames.zarr")
    rows = [119, 0, 64, 63, 0]
    np.testing.assert_array_equal(read_frames(frames, rows), np.stack([frames[r] for r in rows]))
    assert read_frames(frames, []).shape == (0, H, W, 3)


def test_a_small_store_is_read_into_memory_with_the_same_batches(store, monkeypatch):
    root, _ = store
    clips = load_clips(root / "clips")
    in_memory = batch_source(clips)
    assert isinstance(in_memory, np.ndarray) and in_memory.shape == clips.frame_array.shape
    assert isinstance(batch_source(clips, max_bytes=clips.frame_array.nbytes - 1), zarr.Array)
    rows = [119, 0, 64, 63, 0]
    np.testing.assert_array_equal(read_frames(in_memory, rows), read_frames(clips.frame_array, rows))
    assert read_frames(in_memory, []).shape == (0, H, W, 3)
    # The dataset's and MAE's batches, from memory and (the store over the limit) through Zarr.
    dataset = AffordanceDataset(root / "labels", root / "clips", image_size=32)
    mae = FrameBatches(root / "clips", 32, 4, 0.5)
    dataset[0]  # the store is opened when first read
    monkeypatch.setattr(dataset_module, "IN_MEMORY_BYTES", 0)
    zarr_dataset = AffordanceDataset(root / "labels", root / "clips", image_size=32)
    zarr_mae = FrameBatches(root / "clips", 32, 4, 0.5)
    assert isinstance(dataset._frames, np.ndarray) and isinstance(zarr_dataset._frames, zarr.Array)
    assert isinstance(mae.frames, np.ndarray) and isinstance(zarr_mae.frames, zarr.Array)
    for name, value in dataset.batch([5, 3, 5]).items():
        torch.testing.assert_close(value, zarr_dataset.batch([5, 3, 5])[name], rtol=0, atol=0)
    for name, value in mae(7, step_generator(0, 7)).items():
        torch.testing.assert_close(value, zarr_mae(7, step_generator(0, 7))[name], rtol=0, atol=0)


def test_loader_workers_give_the_same_batches(store):
    root, _ = store
    dataset = AffordanceDataset(root / "labels", root / "clips", image_size=32)
    dataset[0]  # the parent has the store in memory before the workers start; they read it through Zarr

    def epoch(workers):
        return list(dataset.loader(8, shuffle=True, num_workers=workers, generator=torch.Generator().manual_seed(5),
                                   pin_memory=False))

    for in_process, from_worker in zip(epoch(0), epoch(2), strict=True):
        torch.testing.assert_close(from_worker, in_process, rtol=0, atol=0)


def steps_indices(step, n=42, batch_size=6):
    return torch.randint(0, n, (batch_size,), generator=torch.Generator().manual_seed(100 + step)).tolist()


@pytest.mark.slow
def test_prefetched_batches_are_the_batches_of_their_steps(store):
    root, labels = store
    dataset = AffordanceDataset(root / "labels", root / "clips", image_size=32)
    assert len(dataset) == 42
    ahead = PrefetchedBatches(dataset, steps_indices, stop=8, workers=2)
    try:
        for step in [0, 1, 2, 5, 6, 7, 8]:  # a jump (a resumed run) and a step past the last
            torch.testing.assert_close(ahead.get(step, steps_indices(step)), dataset.batch(steps_indices(step)),
                                       rtol=0, atol=0)
        ahead._start(0)
        other = [3, 3, 4, 9, 0, 1]  # not what the worker read for step 0: read here instead
        torch.testing.assert_close(ahead.get(0, other), dataset.batch(other), rtol=0, atol=0)
    finally:
        ahead.close()
    with pytest.raises(ValueError, match="workers must be >= 1"):
        PrefetchedBatches(dataset, steps_indices, stop=8, workers=0)
