"""The Zarr stores: the clips' ``frames.zarr`` and the demos' ``<task>.zarr`` groups.

Frames are N x H x W x 3 uint8 RGB, one frame per chunk and 64 per shard file, in a codec of
``ingest.frame_codec`` (lossless Blosc/zstd or JPEG 4:4:4). Here: the codecs, the writer that
appends whole shards, the readers that check the schema version (docs/data.md describes both).
The Parquet tables and the paths are in :mod:`hrp_pipeline.contract`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import imagecodecs.numcodecs
import numcodecs
import numpy as np
import zarr
import zarr.registry
from zarr.codecs.numcodecs import _NumcodecsArrayBytesCodec  # zarr's adapter base, in its __all__
from zarr.errors import ZarrUserWarning

from hrp_pipeline.contract import (ARTIFACT_KEY, SCHEMA_VERSION, VERSION_KEY, DamagedStoreError, SchemaVersionError,
                                   check_version)

FRAMES_DTYPE = np.dtype("uint8")
#: Frames per shard file. Each frame is its own chunk inside a shard, so reading one random
#: frame decodes one frame; grouping frames into shards keeps the file count (and DVC's
#: per-file hashing) small at paper scale.
FRAMES_PER_SHARD = 64


#: Frame codecs (``ingest.frame_codec``): how each one-frame chunk is compressed.
#: ``lossless``: Blosc/zstd with bit shuffling (the frames read back bit for bit).
#: ``jpeg``: JPEG (libjpeg-turbo through imagecodecs) at ``quality``, chroma not subsampled
#: (4:4:4: the skin colour models and the detector read colour); 4-5x smaller, not bit exact.
FRAME_CODECS = ("lossless", "jpeg")


class ImagecodecsJpeg(_NumcodecsArrayBytesCodec, codec_name="imagecodecs_jpeg"):
    """imagecodecs' numcodecs JPEG codec as a Zarr v3 array-to-bytes codec (``numcodecs.imagecodecs_jpeg``).

    Nothing is written by hand here: Zarr's own adapter for numcodecs codecs does the Zarr side
    and imagecodecs the JPEG side. The codec and its settings are in the array's metadata, so a
    store opens without knowing ``ingest.frame_codec``; importing this module registers the codec
    with Zarr and numcodecs, and so does the ``zarr.codecs`` entry point of the installed package
    (plain ``zarr.open_array`` reads the store). Zarr warns that numcodecs codecs are outside the
    Zarr v3 specification (other Zarr implementations may not read them); that is known and
    written in docs/data.md, so the warning is silenced.
    """

    def __init__(self, **codec_config) -> None:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Numcodecs codecs are not in the Zarr version 3",
                                    category=ZarrUserWarning)
            super().__init__(**codec_config)


numcodecs.register_codec(imagecodecs.numcodecs.Jpeg)
zarr.registry.register_codec(ImagecodecsJpeg.codec_name, ImagecodecsJpeg)


@dataclass(frozen=True)
class FrameCodec:
    """How ``frames.zarr`` compresses its frames: ``name`` of ``FRAME_CODECS``, JPEG ``quality``."""

    name: str = "lossless"
    quality: int = 95  # jpeg only: 1..100

    def __post_init__(self) -> None:
        if self.name not in FRAME_CODECS:
            raise ValueError(f"frame codec must be one of {', '.join(FRAME_CODECS)}, got {self.name!r}")
        if not (isinstance(self.quality, int) and 1 <= self.quality <= 100):
            raise ValueError(f"frame quality must be an integer in 1..100, got {self.quality!r}")

    def zarr_codecs(self) -> dict:
        """``serializer`` and ``compressors`` for ``zarr.create_array`` (one chunk = one frame)."""
        if self.name == "jpeg":
            return {"serializer": ImagecodecsJpeg(level=self.quality, subsampling="444"), "compressors": None}
        return {"serializer": "auto",
                "compressors": [zarr.codecs.BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")]}

    def round_trip(self, frames: np.ndarray) -> np.ndarray:
        """``frames`` (T, H, W, 3) as the store will give them back: the same array when lossless."""
        if self.name == "lossless":
            return frames
        codec = imagecodecs.numcodecs.Jpeg(level=self.quality, subsampling="444")
        return np.stack([codec.decode(codec.encode(frame)) for frame in frames])


LOSSLESS = FrameCodec()


def frames_codecs(codec: FrameCodec = LOSSLESS) -> dict:
    """Keyword arguments of ``zarr.create_array`` for frames stored one per chunk."""
    return codec.zarr_codecs()


# ---------------------------------------------------------------------------------------------
# The frame store.
# ---------------------------------------------------------------------------------------------
class FrameStoreWriter:
    """Appends frames to ``frames.zarr``, writing whole shards only (no read-modify-write).

    ``codec`` (``ingest.frame_codec``) is written into the array's metadata; readers need not know
    it. ``stored(frames)`` is what reading the frames back will give (for content hashes).
    """

    def __init__(self, path: Path, height: int, width: int, codec: FrameCodec = LOSSLESS) -> None:
        self.path = Path(path)
        self.frame_shape = (height, width, 3)
        self.codec = codec
        self._array = zarr.create_array(
            store=str(self.path),
            shape=(0, *self.frame_shape),
            chunks=(1, *self.frame_shape),
            shards=(FRAMES_PER_SHARD, *self.frame_shape),
            dtype=FRAMES_DTYPE,
            **frames_codecs(codec),
            overwrite=True,
        )
        self._array.attrs.update({VERSION_KEY: SCHEMA_VERSION, ARTIFACT_KEY: "frames", "layout": "NHWC RGB"})
        self._pending: list[np.ndarray] = []
        self._n_pending = 0
        self.n_frames = 0  # frames accepted so far (written or pending)

    def append(self, frames: np.ndarray) -> int:
        """Queue a clip's frames; returns the store offset of its first frame."""
        if frames.dtype != FRAMES_DTYPE or frames.shape[1:] != self.frame_shape:
            raise ValueError(
                f"frames must be uint8 (T, {', '.join(map(str, self.frame_shape))}), "
                f"got {frames.dtype} {frames.shape}"
            )
        offset = self.n_frames
        self._pending.append(frames)
        self._n_pending += len(frames)
        self.n_frames += len(frames)
        if self._n_pending >= FRAMES_PER_SHARD:
            self._flush(final=False)
        return offset

    def _flush(self, final: bool) -> None:
        if not self._pending:
            return
        buffer = np.concatenate(self._pending)
        n_write = len(buffer) if final else (len(buffer) // FRAMES_PER_SHARD) * FRAMES_PER_SHARD
        start = self._array.shape[0]
        self._array.resize((start + n_write, *self.frame_shape))
        self._array[start : start + n_write] = buffer[:n_write]
        rest = buffer[n_write:]
        self._pending = [rest] if len(rest) else []
        self._n_pending = len(rest)

    def stored(self, frames: np.ndarray) -> np.ndarray:
        return self.codec.round_trip(frames)

    def close(self) -> None:
        self._flush(final=True)


def _open_checked(path: Path, opener, artifact: str, stage: str):
    """``opener(path, mode="r")`` of an existing store whose schema version and kind are checked."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist (has {stage} run? try `dvc repro`).")
    try:
        store = opener(str(path), mode="r")
    except (ValueError, OSError) as err:  # a damaged or truncated zarr.json
        raise DamagedStoreError.of(path, err) from err
    check_version(store.attrs.get(VERSION_KEY), artifact, store.attrs.get(ARTIFACT_KEY), path)
    return store


def open_frames(path: Path) -> zarr.Array:
    """Open ``frames.zarr`` read-only, checking its schema version."""
    return _open_checked(path, zarr.open_array, "frames", "its stage")


# ---------------------------------------------------------------------------------------------
# Demonstrations: one Zarr group per task.
# ---------------------------------------------------------------------------------------------
DEMO_ARRAYS = ("images", "proprio", "actions", "episode_ends", "states")


def demos_path(root: Path, task: str) -> Path:
    """``data/demos/<task>.zarr``: a group with the arrays of ``DEMO_ARRAYS``.

    ``images`` (N, S, S, 3) uint8 RGB (one chunk per frame, :data:`FRAMES_PER_SHARD` chunks per
    file, as the clips' frames: a few hundred files per run, not one per frame), ``proprio`` (N, 4) float32,
    ``actions`` (N, A) float32, ``episode_ends`` (E,) int64: episode e is rows
    ``episode_ends[e-1]:episode_ends[e]``; ``states`` (N, 39) float64, MetaWorld's state vector
    of each frame (hrp_pipeline/sim/state.py: object and goal poses, for the ``pose`` reference
    and the probe). Attributes: task, camera, image_size, the episode seeds,
    success steps and the count of discarded (failed) expert rollouts.
    """
    return Path(root) / f"{task}.zarr"


def episode_of_rows(episode_ends: np.ndarray) -> np.ndarray:
    """``(N,)`` the episode of each row of a demos store, from its ``episode_ends``."""
    ends = np.asarray(episode_ends, np.int64)
    return np.repeat(np.arange(len(ends)), np.diff(np.concatenate([[0], ends])))


def write_demos(path: Path, images: np.ndarray, proprio: np.ndarray, actions: np.ndarray,
                episode_ends: np.ndarray, states: np.ndarray, attrs: dict) -> None:
    group = zarr.open_group(str(path), mode="w")
    s = images.shape[1:]
    group.create_array("images", data=images, chunks=(1, *s), shards=(FRAMES_PER_SHARD, *s), **frames_codecs())
    group.create_array("proprio", data=proprio.astype(np.float32))
    group.create_array("actions", data=actions.astype(np.float32))
    group.create_array("episode_ends", data=episode_ends.astype(np.int64))
    group.create_array("states", data=np.asarray(states, np.float64))
    group.attrs.update({VERSION_KEY: SCHEMA_VERSION, ARTIFACT_KEY: "demos", **attrs})


def open_demos(path: Path) -> zarr.Group:
    group = _open_checked(path, zarr.open_group, "demos", "`demos`")
    missing = [name for name in DEMO_ARRAYS if name not in group]
    if missing:
        raise SchemaVersionError(f"{path} lacks arrays {missing}")
    return group
