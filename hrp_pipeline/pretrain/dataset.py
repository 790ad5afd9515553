"""Label shards + frames as a torch Dataset, for the pre-training stage (and notebooks).

Reading is what limits the rate, not the labels (they are tensors in memory): one frame read
through ``zarr.Array.__getitem__`` spends most of its time in Zarr's hand-off to its event-loop
thread, not in decoding (measured in ``benchmarks/bench_dataset.py``). A store small enough
(:data:`IN_MEMORY_BYTES`: the embedded default's) is therefore read into memory once, and batches
are indexed from there. From a larger one a batch is read in one hand-off: the reads of all its
frames run concurrently on Zarr's loop
(``asyncio.gather`` over ``AsyncArray.getitem``, one chunk = one frame each), then the frames
are converted to float once for the whole batch. The batched path is ``__getitems__`` (which
``torch.utils.data.DataLoader`` calls with the indices of a batch) and :meth:`batch`; a single
``dataset[i]`` is the same path with one index, so both give the same values bit for bit.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterator, Sequence
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
import zarr
from torch.utils.data import (BatchSampler, DataLoader, Dataset, RandomSampler, Sampler, SequentialSampler,
                              get_worker_info)
from zarr.core.sync import sync

from hrp_pipeline import contract
from hrp_pipeline.data import ClipStore, check_made_from, load_clips, read_labels
from hrp_pipeline.images import images_to_float, resize_square

LABEL_NAMES = ("contact", "hand", "object")


#: Frame reads in flight at once within one batch read. More than a few only adds contention
#: for the GIL between Zarr's threads (measured: 8 reads a batch of 64 1.6x faster than 1, and
#: 1.8x faster than all 64 at once, on 2 cores).
READ_CONCURRENCY = 8

#: A frame store of at most this many bytes is read into memory whole, once, and batches are
#: taken from there (:func:`batch_source`). Through Zarr every frame of a batch costs its own
#: hand-off and decode: on 2 cores a batch of 32 took 55-62 ms of a 200-250 ms MAE step, and 8-10
#: ms from memory (docs/design.md, "Frames in memory"). A larger store (Ego4D's) is read batch by
#: batch, as above.
IN_MEMORY_BYTES = 1 << 30
IMAGE_DTYPES = ("float32", "uint8")


async def _read_rows(frames: zarr.AsyncArray, rows: Sequence[int], concurrency: int) -> list[np.ndarray]:
    slots = asyncio.Semaphore(concurrency)

    async def read(row: int) -> np.ndarray:
        async with slots:
            return await frames.getitem(int(row))

    return await asyncio.gather(*(read(row) for row in rows))


def batch_source(store: ClipStore, max_bytes: int | None = None) -> zarr.Array | np.ndarray:
    """What :func:`read_frames` takes batches of ``store``'s frames from: all of them in memory
    when they fit in ``max_bytes`` (None: :data:`IN_MEMORY_BYTES`), else the Zarr array."""
    frames = store.frame_array
    return store.all_frames() if frames.nbytes <= (IN_MEMORY_BYTES if max_bytes is None else max_bytes) else frames


def read_frames(frames: zarr.Array | np.ndarray, rows: Sequence[int],
                concurrency: int = READ_CONCURRENCY) -> np.ndarray:
    """Rows ``rows`` of a frame store, (B, H, W, 3) uint8: indexed in memory (an array of
    :func:`batch_source`), or read from Zarr concurrently in one call; the same values either way."""
    if isinstance(frames, np.ndarray):
        return frames[np.asarray(rows, dtype=np.intp)]
    if len(rows) == 0:
        return np.empty((0, *frames.shape[1:]), dtype=frames.dtype)
    return np.stack(sync(_read_rows(frames.async_array, rows, concurrency)))


def frames_to_images(frames: np.ndarray, image_size: int | None = None, dtype: str = "float32") -> torch.Tensor:
    """(B, H, W, 3) uint8 frames to (B, 3, S, S) images (S = ``image_size`` or as stored).

    ``float32``: in [0, 1]; one pass converts and transposes, then an in-place division by 255;
    the resize (when S differs) is :func:`hrp_pipeline.images.resize_square`, the one the
    policies use when they act, so training and acting see the same pixels. ``uint8``: 0..255,
    resized in uint8 (antialiased bilinear, rounded: within one grey level of the float path),
    left in channels-last memory (``torch.channels_last``: the decoded frames as they are, no
    transposing copy); a quarter of the bytes to copy to a GPU, converted there with
    :func:`to_float`.
    """
    source = torch.from_numpy(frames).permute(0, 3, 1, 2)  # a view: channels-last memory, no copy
    if dtype == "uint8":
        return source if image_size is None else resize_square(source, image_size)
    images = torch.empty(source.shape, dtype=torch.float32).copy_(source).div_(255.0)
    if image_size is not None:
        images = resize_square(images, image_size)
    return images


#: uint8 images (on any device) as float32 in [0, 1], the values of the ``float32`` items.
to_float = images_to_float


class AffordanceDataset(Dataset):
    """One item per label row: the frame and its three labels with their masks.

    Items are dicts of tensors: ``image`` (3, S, S) float32 in [0, 1] (S = ``image_size``, or the
    stored frame size; with ``image_dtype="uint8"``, uint8 0..255 for :func:`to_float` on the
    GPU), ``contact``  (2 x modes), ``hand`` (2), ``object`` (4), and
    ``contact_mask`` / ``hand_mask`` / ``object_mask`` (float32 scalars, 0 or 1). Labels are
    normalised to the frame, so resizing the image leaves them unchanged. Frames are read from
    ``data/clips`` when first needed (into memory when the store is small: :func:`batch_source`;
    each DataLoader worker opens the store itself and reads it through Zarr). :meth:`batch` gives the
    same as stacking the items, in one read; :meth:`loader` is a DataLoader that uses it.
    """

    def __init__(self, labels_dir: str | Path = contract.LABELS_DIR, clips_dir: str | Path = contract.CLIPS_DIR,
                 image_size: int | None = None, image_dtype: str = "float32") -> None:
        if image_dtype not in IMAGE_DTYPES:
            raise ValueError(f"image_dtype must be one of {', '.join(IMAGE_DTYPES)}, got {image_dtype!r}")
        self.labels_dir, self.clips_dir, self.image_size = Path(labels_dir), Path(clips_dir), image_size
        self.image_dtype = image_dtype
        rows = read_labels(self.labels_dir)
        store = load_clips(self.clips_dir)
        check_made_from([contract.LabelsLayout(self.labels_dir).clip_qa], store, str(self.labels_dir), "extract")
        manifest = store.manifest.set_index("clip_id")
        missing = sorted(set(rows.clip_id) - set(manifest.index))
        if missing:
            raise ValueError(f"{self.labels_dir} has labels for clips not in {self.clips_dir}: {missing[:5]}")
        self.frame_rows = (manifest.frame_offset.loc[rows.clip_id].to_numpy() + rows.frame_index.to_numpy()).astype(np.int64)
        self.labels = {name: torch.tensor(np.stack(rows[name].map(np.asarray)), dtype=torch.float32)
                       for name in LABEL_NAMES}
        self.masks = {f"{name}_mask": torch.tensor(rows[f"{name}_mask"].to_numpy(), dtype=torch.float32)
                      for name in LABEL_NAMES}

    @cached_property
    def _frames(self) -> zarr.Array | np.ndarray:
        store = load_clips(self.clips_dir)
        # A DataLoader worker reads through Zarr: reading is what it is there for, and a copy of
        # the store in every worker would multiply the memory by their number.
        return store.frame_array if get_worker_info() is not None else batch_source(store)

    def __len__(self) -> int:
        return len(self.frame_rows)

    def batch(self, indices: Sequence[int] | torch.Tensor, pin_memory: bool = False) -> dict[str, torch.Tensor]:
        """The items ``indices`` stacked: ``image`` (B, 3, S, S) and each label (B, ...); one read.

        ``pin_memory``: page-locked tensors, for fast (and ``non_blocking``) copies to a CUDA device.
        """
        index = torch.as_tensor(indices, dtype=torch.int64)
        if index.ndim != 1:
            raise ValueError(f"indices must be one-dimensional, got shape {tuple(index.shape)}")
        frames = read_frames(self._frames, self.frame_rows[index.numpy()])
        batch = {"image": frames_to_images(frames, self.image_size, self.image_dtype)}
        batch.update({name: values[index] for name, values in self.labels.items()})
        batch.update({name: values[index] for name, values in self.masks.items()})
        if pin_memory:
            batch = {name: value.pin_memory() for name, value in batch.items()}
        return batch

    def __getitems__(self, indices: list[int]) -> list[dict[str, torch.Tensor]]:
        """What ``DataLoader(dataset, batch_size=B)`` asks for: the batch's items, read at once."""
        batch = self.batch(indices)
        return [{name: value[i] for name, value in batch.items()} for i in range(len(indices))]

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return self.__getitems__([int(index)])[0]

    def loader(self, batch_size: int, shuffle: bool = True, num_workers: int = 0, drop_last: bool = False,
               pin_memory: bool | None = None, generator: torch.Generator | None = None) -> DataLoader:
        """A DataLoader of whole batches, each built by :meth:`batch` in a worker (no per-item collation).

        ``pin_memory`` None: pinned when CUDA is available (the copy to the GPU then needs no
        staging buffer and can overlap compute with ``non_blocking=True``).
        """
        sampler = RandomSampler(self, generator=generator) if shuffle else SequentialSampler(self)
        pin = torch.cuda.is_available() if pin_memory is None else pin_memory
        return DataLoader(_Batches(self), sampler=BatchSampler(sampler, batch_size, drop_last), batch_size=None,
                          num_workers=num_workers, pin_memory=pin, persistent_workers=num_workers > 0)

    def __getstate__(self) -> dict:  # workers open the store themselves (an open zarr.Array holds a loop)
        state = dict(self.__dict__)
        state.pop("_frames", None)
        return state


class _Batches(Dataset):
    """The dataset indexed by a list of indices (a BatchSampler's), giving :meth:`AffordanceDataset.batch`."""

    def __init__(self, dataset: AffordanceDataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, indices: list[int]) -> dict[str, torch.Tensor]:
        return self.dataset.batch(indices)


class _IndexedBatches(Dataset):
    """Like :class:`_Batches`, with the indices beside the batch (to check what was read ahead)."""

    def __init__(self, dataset: AffordanceDataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, indices: list[int]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        return torch.as_tensor(indices, dtype=torch.int64), self.dataset.batch(indices)


class _StepIndices(Sampler):
    def __init__(self, indices_at: Callable[[int], list[int]], start: int, stop: int) -> None:
        self.indices_at, self.start, self.stop = indices_at, start, stop

    def __iter__(self) -> Iterator[list[int]]:
        return (self.indices_at(step) for step in range(self.start, self.stop))

    def __len__(self) -> int:
        return max(0, self.stop - self.start)


class PrefetchedBatches:
    """The batches of steps ``start, start + 1, ... < stop``, read ahead by ``workers`` processes.

    For a training loop whose batch indices are a function of the step (``indices_at(step)``,
    picklable: the workers call it): ``get(step, indices)`` returns ``dataset.batch(indices)``,
    read by a DataLoader worker while the model trained on the steps before. The indices the
    worker read are checked against ``indices``; a step out of turn (a resumed run) restarts the
    read-ahead there, and indices that differ are read here and now, so the batch is always
    exactly ``dataset.batch(indices)``.
    """

    def __init__(self, dataset: AffordanceDataset, indices_at: Callable[[int], list[int]], stop: int, workers: int,
                 pin_memory: bool = False) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.dataset, self.indices_at, self.stop = dataset, indices_at, stop
        self.workers, self.pin_memory = workers, pin_memory
        self._batches: Iterator | None = None
        self._next_step = -1

    def _start(self, step: int) -> None:
        self.close()
        loader = DataLoader(_IndexedBatches(self.dataset), sampler=_StepIndices(self.indices_at, step, self.stop),
                            batch_size=None, num_workers=self.workers, pin_memory=self.pin_memory)
        self._batches, self._next_step = iter(loader), step

    def get(self, step: int, indices: Sequence[int] | torch.Tensor) -> dict[str, torch.Tensor]:
        indices = torch.as_tensor(indices, dtype=torch.int64)
        if step >= self.stop:
            return self.dataset.batch(indices)
        if self._batches is None or step != self._next_step:
            self._start(step)
        read, batch = next(self._batches)
        self._next_step += 1
        return batch if torch.equal(read, indices) else self.dataset.batch(indices)

    def close(self) -> None:
        """Stop the workers: dropping the DataLoader's iterator shuts them down."""
        self._batches = None

