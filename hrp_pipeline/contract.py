"""The data contract: every on-disk layout of the pipeline, in one place.

Stages write and read their artifacts only through this module, and so can a notebook:
paths, Zarr array names, dtypes, chunking, Parquet schemas and the schema version stored in
each artifact live here. ``docs/data.md`` describes the same layouts for people.

Versioning: every Parquet file carries ``SCHEMA_VERSION`` in its schema metadata under
``hrp_schema_version`` (plus the artifact kind under ``hrp_artifact``) and every Zarr array carries
it in its attributes. Readers check both and raise :class:`SchemaVersionError` on a mismatch, so
that an artifact written by another version of the pipeline is never silently misread.
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import imagecodecs.numcodecs
import numcodecs
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import zarr
import zarr.registry
from zarr.codecs.numcodecs import _NumcodecsArrayBytesCodec  # zarr's adapter base, in its __all__
from zarr.errors import ZarrUserWarning

#: Bump when any layout below changes incompatibly.
SCHEMA_VERSION = 2

VERSION_KEY = "hrp_schema_version"
ARTIFACT_KEY = "hrp_artifact"


class SchemaVersionError(RuntimeError):
    """An artifact was written with a different schema version (or by something else)."""


class DamagedStoreError(RuntimeError):
    """An artifact's file exists but cannot be read (truncated, overwritten, disk error)."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{path} is damaged ({reason}); `hrp-pipeline verify --repair` restores it from the DVC "
                         f"cache or re-runs its stage (or re-run it yourself: `dvc repro`)")


# ---------------------------------------------------------------------------------------------
# Paths. Stage outputs live under data/ (DVC-tracked, git-ignored).
# ---------------------------------------------------------------------------------------------
CLIPS_DIR = Path("data/clips")
DETECTIONS_DIR = Path("data/detections")
LABELS_DIR = Path("data/labels")
DEMOS_DIR = Path("data/demos")
#: Persistent per-clip detection cache: outside every DVC output, so `dvc repro` keeps it.
DETECT_CACHE_DIR = Path(".cache/detect")


def shard_part(root: Path, stem: str, shard_index: int, num_shards: int, suffix: str = "") -> Path:
    """``root/<stem>-shard-IIIII-of-NNNNN<suffix>``: what shard ``shard_index`` of a ``--num-shards``
    job array writes into a stage's output folder before ``--merge`` (hrp_pipeline/shards.py)."""
    return Path(root) / f"{stem}-shard-{shard_index:05d}-of-{num_shards:05d}{suffix}"


def shard_record(root: Path, stage: str, shard_index: int, num_shards: int) -> Path:
    """The JSON record a shard writes last, next to its part: ``<stage>-part-shard-IIIII-of-NNNNN.json``."""
    return shard_part(root, f"{stage}-part", shard_index, num_shards, ".json")


@dataclass(frozen=True)
class ClipsLayout:
    """Files of the ``ingest`` stage output directory (``data/clips`` by default)."""

    root: Path

    @property
    def frames(self) -> Path:
        """Zarr v3 array store with every frame of every clip, clips back to back."""
        return self.root / "frames.zarr"

    @property
    def manifest(self) -> Path:
        """One row per kept clip (``MANIFEST_SCHEMA``)."""
        return self.root / "manifest.parquet"

    @property
    def rejects(self) -> Path:
        """One row per clip that was skipped, with the reason (``REJECTS_SCHEMA``)."""
        return self.root / "rejects.parquet"

    @property
    def ground_truth(self) -> Path:
        """Synthetic source only: per-frame ground truth (``GROUND_TRUTH_SCHEMA``)."""
        return self.root / "ground_truth.parquet"

    @property
    def summary(self) -> Path:
        """Counts of the run, JSON (also printed by the stage)."""
        return self.root / "summary.json"

    def part(self, shard_index: int, num_shards: int) -> Path:
        """A shard's clips before the merge: a folder with ``frames.zarr`` and ``ground_truth.parquet``."""
        return shard_part(self.root, "ingest", shard_index, num_shards)


@dataclass(frozen=True)
class DetectionsLayout:
    """Files of the ``detect`` stage output directory (``data/detections`` by default).

    A single run writes one part, ``detections.parquet``; a cluster job array run with
    ``--num-shards N`` writes one part per shard, ``detections-shard-00003-of-00010.parquet``.
    The parts together are the table; readers concatenate them in manifest order.
    """

    root: Path

    def part(self, shard_index: int = 0, num_shards: int = 1) -> Path:
        if num_shards == 1:
            return self.root / "detections.parquet"
        return shard_part(self.root, "detections", shard_index, num_shards, ".parquet")

    def parts(self) -> list[Path]:
        return sorted(self.root.glob("detections*.parquet"))

    @property
    def summary(self) -> Path:
        return self.root / "summary.json"


@dataclass(frozen=True)
class LabelsLayout:
    """Files of the ``extract`` stage output directory (``data/labels`` by default)."""

    root: Path

    def shard(self, index: int) -> Path:
        return self.root / f"shard-{index:05d}.parquet"

    def shards(self) -> list[Path]:
        return sorted(self.root.glob("shard-*.parquet"))

    def part(self, shard_index: int, num_shards: int) -> Path:
        """A shard's labels before the merge (``LABELS_PART_SCHEMA``)."""
        return shard_part(self.root, "labels", shard_index, num_shards, ".parquet")

    @property
    def summary(self) -> Path:
        return self.root / "summary.json"

    @property
    def clip_qa(self) -> Path:
        """Per-clip homography share, label coverage and the flag of degraded clips (``CLIP_QA_SCHEMA``)."""
        return self.root / "clips.parquet"


# ---------------------------------------------------------------------------------------------
# Frames: one Zarr array, N x H x W x 3 uint8 RGB.
# ---------------------------------------------------------------------------------------------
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
# Parquet schemas.
# ---------------------------------------------------------------------------------------------
def _box() -> pa.DataType:
    return pa.list_(pa.float32(), 4)


def _point() -> pa.DataType:
    return pa.list_(pa.float32(), 2)


MANIFEST_SCHEMA = pa.schema(
    [
        pa.field("clip_id", pa.string(), nullable=False),
        pa.field("source", pa.string(), nullable=False),  # synthetic | sim_play | video_dir | ego4d
        pa.field("video_path", pa.string()),  # null for synthetic clips
        pa.field("start_sec", pa.float64(), nullable=False),  # in the source video
        pa.field("end_sec", pa.float64(), nullable=False),
        pa.field("fps", pa.float32(), nullable=False),  # sampling rate of the stored frames
        pa.field("n_frames", pa.int32(), nullable=False),
        pa.field("frame_offset", pa.int64(), nullable=False),  # index of frame 0 in frames.zarr
        pa.field("height", pa.int32(), nullable=False),
        pa.field("width", pa.int32(), nullable=False),
        pa.field("content_hash", pa.string(), nullable=False),  # sha256 of the decoded frames
    ]
)

#: Reasons a clip can be rejected, as written in ``rejects.parquet``.
REJECT_REASONS = ("missing_file", "unreadable", "truncated", "empty", "too_short", "bad_annotation")

REJECTS_SCHEMA = pa.schema(
    [
        pa.field("clip_id", pa.string()),
        pa.field("source", pa.string(), nullable=False),
        pa.field("video_path", pa.string()),
        pa.field("start_sec", pa.float64()),
        pa.field("end_sec", pa.float64()),
        pa.field("reason", pa.string(), nullable=False),  # one of REJECT_REASONS
        pa.field("detail", pa.string(), nullable=False),  # human-readable explanation
    ]
)

GROUND_TRUTH_SCHEMA = pa.schema(
    [
        pa.field("clip_id", pa.string(), nullable=False),
        pa.field("frame_index", pa.int32(), nullable=False),  # within the clip
        pa.field("plane_to_frame", pa.list_(pa.float64(), 9), nullable=False),  # 3x3 row-major
        pa.field("wrist_xy", _point(), nullable=False),  # pixels
        pa.field("hand_box", _box(), nullable=False),  # x1, y1, x2, y2 pixels
        pa.field("hand_side", pa.int8(), nullable=False),  # 0 left, 1 right
        pa.field("contact_state", pa.int8(), nullable=False),  # 100DOH codes: 0 none, 3, 4
        pa.field("object_box", _box(), nullable=False),
        pa.field("contact_frame", pa.int32(), nullable=False),  # first contact frame, -1 none
        pa.field("contact_points", pa.list_(_point()), nullable=False),  # pixels, may be empty
        pa.field("skin_band", pa.string(), nullable=False),  # light | medium | dark (ITA of skin_rgb)
        pa.field("skin_rgb", pa.list_(pa.float32(), 3), nullable=False),  # the hand's tone, RGB 0..255
        pa.field("background", pa.string(), nullable=False),  # table photo, e.g. skimage:coffee; procedural
        pa.field("background_kind", pa.string(), nullable=False),  # skin_toned, wood, warm, neutral, cool, procedural
    ]
)

DETECTIONS_SCHEMA = pa.schema(
    [
        pa.field("clip_id", pa.string(), nullable=False),
        pa.field("frame_index", pa.int32(), nullable=False),  # within the clip
        pa.field("hand_side", pa.int8(), nullable=False),  # 0 left, 1 right
        pa.field("hand_box", _box(), nullable=False),  # x1, y1, x2, y2 frame pixels
        pa.field("hand_score", pa.float32(), nullable=False),
        pa.field("contact_state", pa.int8(), nullable=False),  # 100DOH: 0 none .. 4 fixed
        pa.field("has_object", pa.bool_(), nullable=False),  # a matched active object
        pa.field("object_box", _box(), nullable=False),  # zeros when has_object is false
        pa.field("object_score", pa.float32(), nullable=False),  # 0 when has_object is false
        pa.field("wrist_xy", _point(), nullable=False),  # the detector's wrist, or the box centre
        pa.field("wrist_from_detector", pa.bool_(), nullable=False),  # false: wrist_xy = box centre
    ]
)

#: Number of GMM means in the contact label (``extract.contact_modes``; the paper uses 5).
LABELS_SCHEMA = pa.schema(
    [
        pa.field("clip_id", pa.string(), nullable=False),
        pa.field("frame_index", pa.int32(), nullable=False),  # the input frame, in data/clips
        # Labels, normalised to [0, 1] by the frame width (x) and height (y); zeros when masked.
        pa.field("contact", pa.list_(pa.float32()), nullable=False),  # 2 x contact_modes: x0, y0, x1, ...
        pa.field("contact_mask", pa.bool_(), nullable=False),
        pa.field("hand", pa.list_(pa.float32(), 2), nullable=False),  # future wrist x, y
        pa.field("hand_mask", pa.bool_(), nullable=False),
        pa.field("object", pa.list_(pa.float32(), 4), nullable=False),  # active object x1, y1, x2, y2
        pa.field("object_mask", pa.bool_(), nullable=False),
        # Homography quality: the fewest RANSAC inliers along the chain each label used (0: none).
        pa.field("contact_inliers", pa.int32(), nullable=False),
        pa.field("hand_inliers", pa.int32(), nullable=False),
        pa.field("object_inliers", pa.int32(), nullable=False),
        pa.field("contact_frame", pa.int32(), nullable=False),  # the clip's first contact, -1 none
        pa.field("hand_side", pa.int8(), nullable=False),  # the hand the labels follow, -1 none
    ]
)



def _as_float64(f: pa.Field) -> pa.Field:
    if pa.types.is_fixed_size_list(f.type):
        return f.with_type(pa.list_(pa.float64(), f.type.list_size))
    return f.with_type(pa.list_(pa.float64())) if pa.types.is_list(f.type) else f


#: A shard's labels before ``extract --merge``: the labels in float64, as computed, so that the
#: merge measures the run's QA on the very values the single run measures it on.
LABELS_PART_SCHEMA = pa.schema([_as_float64(f) for f in LABELS_SCHEMA])

#: One row per clip of ``extract``: how well its labels came out (``data/labels/clips.parquet``).
CLIP_QA_SCHEMA = pa.schema(
    [
        pa.field("clip_id", pa.string(), nullable=False),
        pa.field("n_frames", pa.int32(), nullable=False),
        pa.field("homography_share", pa.float32(), nullable=False),  # consecutive pairs with a homography
        pa.field("contact_labels", pa.int32(), nullable=False),
        pa.field("hand_labels", pa.int32(), nullable=False),
        pa.field("object_labels", pa.int32(), nullable=False),
        pa.field("hand_coverage", pa.float32()),  # hand labels / frames with t + k in the clip; null: none
        pa.field("has_contact", pa.bool_(), nullable=False),
        pa.field("skin_ambiguity", pa.float32()),  # background share of skin colour; null: no hand boxes
        pa.field("forearm_mask_implausible", pa.int32(), nullable=False),  # frames, see extract/labels.py
        pa.field("degraded", pa.bool_(), nullable=False),  # far below the run's typical values
        pa.field("reason", pa.string(), nullable=False),  # why, in words ("" when not degraded)
    ]
)

_SCHEMAS = {
    "labels": LABELS_SCHEMA,
    "labels_part": LABELS_PART_SCHEMA,
    "clip_qa": CLIP_QA_SCHEMA,
    "detections": DETECTIONS_SCHEMA,
    "manifest": MANIFEST_SCHEMA,
    "rejects": REJECTS_SCHEMA,
    "ground_truth": GROUND_TRUTH_SCHEMA,
}


def _with_metadata(schema: pa.Schema, artifact: str) -> pa.Schema:
    return schema.with_metadata({VERSION_KEY: str(SCHEMA_VERSION), ARTIFACT_KEY: artifact})


def write_table(
    path: Path,
    artifact: str,
    columns: dict[str, list | np.ndarray | pa.Array],
    extra_metadata: dict[str, str] | None = None,
) -> None:
    """Write one artifact's table with its contract schema, atomically (temp file + rename)."""
    schema = _with_metadata(_SCHEMAS[artifact], artifact)
    if extra_metadata:
        schema = schema.with_metadata({**schema.metadata, **{k.encode(): v.encode() for k, v in extra_metadata.items()}})
    table = pa.table({name: columns[name] for name in schema.names}, schema=schema)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


def check_version(found: object, expected_artifact: str, found_artifact: object, where: Path) -> None:
    if found is None:
        raise SchemaVersionError(
            f"{where} has no {VERSION_KEY!r}: it was not written by hrp-pipeline. "
            f"Re-create it with `dvc repro`."
        )
    if str(found) != str(SCHEMA_VERSION):
        raise SchemaVersionError(
            f"{where} has schema version {found}, but this hrp-pipeline reads version "
            f"{SCHEMA_VERSION}. Re-run the stage that wrote it (`dvc repro`), or install the "
            f"hrp-pipeline version that wrote it."
        )
    if found_artifact is not None and found_artifact != expected_artifact:
        raise SchemaVersionError(f"{where} holds a {found_artifact!r} table, expected {expected_artifact!r}.")


def read_table(path: Path, artifact: str) -> pa.Table:
    """Read one artifact's table, checking its schema version and columns."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist (has its stage run? try `dvc repro`).")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        raise DamagedStoreError(path, str(err).split(". ")[0]) from err
    meta = table.schema.metadata or {}
    version = meta.get(VERSION_KEY.encode())
    kind = meta.get(ARTIFACT_KEY.encode())
    check_version(
        None if version is None else version.decode(),
        artifact,
        None if kind is None else kind.decode(),
        path,
    )
    expected = _SCHEMAS[artifact]
    missing = [name for name in expected.names if name not in table.schema.names]
    if missing:
        raise SchemaVersionError(f"{path} lacks columns {missing} of the {artifact!r} schema.")
    return table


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


def open_frames(path: Path) -> zarr.Array:
    """Open ``frames.zarr`` read-only, checking its schema version."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist (has its stage run? try `dvc repro`).")
    array = zarr.open_array(str(path), mode="r")
    check_version(array.attrs.get(VERSION_KEY), "frames", array.attrs.get(ARTIFACT_KEY), path)
    return array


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
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist (has `demos` run? try `dvc repro`).")
    group = zarr.open_group(str(path), mode="r")
    check_version(group.attrs.get(VERSION_KEY), "demos", group.attrs.get(ARTIFACT_KEY), path)
    missing = [name for name in DEMO_ARRAYS if name not in group]
    if missing:
        raise SchemaVersionError(f"{path} lacks arrays {missing}")
    return group


# ---------------------------------------------------------------------------------------------
# Atomic directories and small JSON files.
# ---------------------------------------------------------------------------------------------
@contextmanager
def atomic_directory(final: Path) -> Iterator[Path]:
    """Yield a temporary sibling directory, renamed to ``final`` only if the block succeeds.

    A killed or failed stage leaves at most a ``.<name>.tmp-<pid>`` directory, never something
    that a later stage could mistake for complete output.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)


def replace_atomically(path: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` to a temporary sibling, then rename it over ``path``.

    Never writes into an existing file: with DVC's hard- or symlinked cache (``.dvc/config``) an
    output file shares its bytes with the cache, and writing into it would change the cache too.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json(path: Path, payload: dict) -> None:
    text = json.dumps({VERSION_KEY: SCHEMA_VERSION, **payload}, indent=2, sort_keys=False) + "\n"
    replace_atomically(path, lambda tmp: tmp.write_text(text))
