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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from hrp_pipeline import atomic

#: Bump when any layout below changes incompatibly.
SCHEMA_VERSION = 2

VERSION_KEY = "hrp_schema_version"
ARTIFACT_KEY = "hrp_artifact"


class SchemaVersionError(RuntimeError):
    """An artifact was written with a different schema version (or by something else)."""


class DamagedStoreError(RuntimeError):
    """An artifact's file exists but cannot be read (truncated, overwritten, disk error)."""

    def __init__(self, path: Path, reason: str) -> None:
        self.path, self.reason = path, reason
        super().__init__(f"{path} is damaged ({reason}); `hrp-pipeline verify --repair` restores it from the DVC "
                         f"cache or re-runs its stage (or re-run it yourself: `dvc repro`)")

    def __reduce__(self):  # raised in worker processes: pickled with its own arguments
        return type(self), (self.path, self.reason)

    @classmethod
    def of(cls, path: Path, err: BaseException) -> DamagedStoreError:
        """The error for ``path`` whose reader failed with ``err``: its first sentence as the reason
        (pyarrow, zarr and safetensors explain at length, over several lines)."""
        return cls(Path(path), str(err).split("\n")[0].split(". ")[0])


class MismatchedInputsError(ValueError):
    """A stage's inputs come from different runs: e.g. detections made on other clips than the
    clips folder holds (same ids, other frames), so that every label would be silently wrong."""


#: Schema metadata key of the detections parts and the labels' clip table: the clips they were
#: made from, as JSON ``{clip_id: content_hash}`` (the manifest's hash of the clip's frames).
CLIPS_KEY = "hrp_pipeline.clips"


def clips_metadata(clip_ids, content_hashes) -> dict[str, str]:
    """The ``extra_metadata`` of :func:`write_table` that records the clips an output was made from."""
    return {CLIPS_KEY: json.dumps(dict(zip(map(str, clip_ids), map(str, content_hashes))), sort_keys=True)}


def recorded_clips(path: Path) -> dict[str, str] | None:
    """The clips a table records it was made from (:func:`clips_metadata`); None if it records none
    (or there is no such file: a table written by hand, or by an older run)."""
    if not Path(path).is_file():
        return None
    try:
        value = (pq.read_schema(path).metadata or {}).get(CLIPS_KEY.encode())
    except (pa.ArrowException, OSError) as err:
        raise DamagedStoreError.of(path, err) from err
    return None if value is None else json.loads(value.decode())


def read_json(path: Path, kind: type = dict, allow_empty: bool = False):
    """A JSON output of the pipeline (metrics, records) of type ``kind``, or DamagedStoreError naming it."""
    path = Path(path)
    try:
        value = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError, IsADirectoryError) as err:
        raise DamagedStoreError(path, f"not a JSON file: {type(err).__name__}") from err
    if not isinstance(value, kind) or not (value or allow_empty):
        raise DamagedStoreError(path, f"expected a non-empty JSON {kind.__name__}, got {type(value).__name__}")
    return value


# ---------------------------------------------------------------------------------------------
# Paths. Stage outputs live under data/ (DVC-tracked, git-ignored).
# ---------------------------------------------------------------------------------------------
CLIPS_DIR = Path("data/clips")
DETECTIONS_DIR = Path("data/detections")
LABELS_DIR = Path("data/labels")
DEMOS_DIR = Path("data/demos")
#: Persistent per-clip detection cache: outside every DVC output, so `dvc repro` keeps it.
DETECT_CACHE_DIR = Path(".cache/detect")
#: The two files of a trained policy's folder (``train_policy`` writes them, ``evaluate`` reads them).
POLICY_WEIGHTS, POLICY_METADATA = "policy.safetensors", "policy.json"
#: Persistent per-job rollout cache (``evaluate``): outside every DVC output, so `dvc repro` keeps it.
ROLLOUT_CACHE_DIR = Path(".cache/rollouts")
#: Persistent cache of frozen-mode demo embeddings (``train_policy``), shared by the policy seeds
#: of one encoder: outside every DVC output, so `dvc repro` keeps it.
EMBEDDING_CACHE_DIR = Path(".cache/embeddings")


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
    atomic.replace_atomically(Path(path), lambda tmp: pq.write_table(table, tmp, compression="zstd"))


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
        raise DamagedStoreError.of(path, err) from err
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
# Small JSON files (metrics, metadata), schema-versioned.
# ---------------------------------------------------------------------------------------------
def write_json(path: Path, payload: dict) -> None:
    text = json.dumps({VERSION_KEY: SCHEMA_VERSION, **payload}, indent=2, sort_keys=False) + "\n"
    atomic.replace_atomically(path, lambda tmp: tmp.write_text(text))
