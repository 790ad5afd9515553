"""Label shards + frames as a torch Dataset, for the pre-training stage (and notebooks)."""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from hrp_pipeline import contract
from hrp_pipeline.data import load_clips
from hrp_pipeline.extract.pipeline import read_labels
from hrp_pipeline.images import resize_square


class AffordanceDataset(Dataset):
    """One item per label row: the frame and its three labels with their masks.

    Items are dicts of tensors: ``image`` (3, S, S) float32 in [0, 1] (S = ``image_size``, or the
    stored frame size), ``contact`` (2 x modes), ``hand`` (2), ``object`` (4), and
    ``contact_mask`` / ``hand_mask`` / ``object_mask`` (float32 scalars, 0 or 1). Labels are
    normalised to the frame, so resizing the image leaves them unchanged. Frames are read lazily
    from ``data/clips`` (each DataLoader worker opens the store itself).
    """

    def __init__(self, labels_dir: str | Path = contract.LABELS_DIR, clips_dir: str | Path = contract.CLIPS_DIR,
                 image_size: int | None = None) -> None:
        self.labels_dir, self.clips_dir, self.image_size = Path(labels_dir), Path(clips_dir), image_size
        rows = read_labels(self.labels_dir)
        manifest = load_clips(self.clips_dir).manifest.set_index("clip_id")
        missing = sorted(set(rows.clip_id) - set(manifest.index))
        if missing:
            raise ValueError(f"{self.labels_dir} has labels for clips not in {self.clips_dir}: {missing[:5]}")
        self.frame_rows = (manifest.frame_offset.loc[rows.clip_id].to_numpy() + rows.frame_index.to_numpy()).astype(np.int64)
        self.labels = {name: torch.tensor(np.stack(rows[name].map(np.asarray)), dtype=torch.float32)
                       for name in ("contact", "hand", "object")}
        self.masks = {f"{name}_mask": torch.tensor(rows[f"{name}_mask"].to_numpy(), dtype=torch.float32)
                      for name in ("contact", "hand", "object")}

    @cached_property
    def _frames(self):
        return load_clips(self.clips_dir).frame_array

    def __len__(self) -> int:
        return len(self.frame_rows)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        frame = torch.from_numpy(np.ascontiguousarray(self._frames[int(self.frame_rows[index])]))
        image = frame.permute(2, 0, 1).float().div_(255.0)
        if self.image_size is not None:
            image = resize_square(image[None], self.image_size)[0]
        item = {"image": image}
        item.update({name: values[index] for name, values in self.labels.items()})
        item.update({name: values[index] for name, values in self.masks.items()})
        return item
