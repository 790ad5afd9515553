"""Per-clip detection cache: detection is the expensive step at paper scale (150K clips).

An entry holds one clip's detections and is keyed by
``sha256(frame-content hash, detector name, detector code version, detector config, inputs)``
(the code version measured from the source: :attr:`~hrp_pipeline.detect.base.Detector.code_version`),
so re-running after adding clips detects only the new ones, and changing a detector param
re-detects only under that detector. Entries are Parquet files written atomically (temp file +
rename), so concurrent workers and killed runs never leave a half-written entry. The cache lives
outside every DVC output (``.cache/detect`` by default) and so survives ``dvc repro``.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from hrp_pipeline import contract
from hrp_pipeline.detect.base import ClipInfo, Detector, from_frame, to_columns
from hrp_pipeline.detect.types import ClipDetections
from hrp_pipeline.hashing import json_sha256

SKIPPED_KEY = "hrp_skipped"


def cache_key(detector: Detector, clip: ClipInfo) -> str:
    payload = {
        "content_hash": clip.content_hash,
        "detector": detector.name,
        "code": detector.code_version,
        "config": detector.cache_config(),
        "inputs": detector.input_fingerprint(clip),
    }
    return json_sha256(payload)


class DetectionCache:
    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.parquet"

    def __contains__(self, key: str) -> bool:
        return self.path(key).exists()

    def put(self, key: str, detections: ClipDetections) -> None:
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        contract.write_table(path, "detections", to_columns(detections),
                             extra_metadata={SKIPPED_KEY: json.dumps(dict(detections.skipped))})

    def get(self, key: str, clip_id: str) -> ClipDetections:
        """The cached detections, relabelled with ``clip_id`` (clips with equal frames share entries)."""
        table = contract.read_table(self.path(key), "detections")
        detections = from_frame(table.to_pandas(), clip_id)
        detections.skipped = Counter(json.loads(table.schema.metadata[SKIPPED_KEY.encode()]))
        return detections
