"""Shards of a per-clip stage for cluster job arrays: which clips a job takes, its part files, the merge.

A stage run with ``--shard-index I --num-shards N`` processes every N-th clip of its list
(:func:`shard_of`) and writes only its own part into the output folder, named
``<stem>-shard-IIIII-of-NNNNN<suffix>`` (:func:`hrp_pipeline.contract.shard_part`), next to the parts of the other jobs.
Each part carries a small JSON record (:func:`write_record`): the shard, the number of shards and
a fingerprint of the run's inputs and params. ``--merge --num-shards N`` then reads the records
(:func:`read_records`), which fails with the reason when a part is missing, a part of another
``N`` or of other inputs is there, or a clip is in two parts, and writes exactly what the single
run writes.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TypeVar

from hrp_pipeline import contract
from hrp_pipeline.hashing import json_sha256

T = TypeVar("T")


class ShardError(RuntimeError):
    """The parts of a sharded run cannot be merged (missing, duplicate or inconsistent)."""


def check_shard(shard_index: int, num_shards: int) -> None:
    if num_shards < 1 or not 0 <= shard_index < num_shards:
        raise ShardError(f"need 0 <= shard_index < num_shards, got --shard-index {shard_index} of --num-shards {num_shards}")


def shard_of(items: Sequence[T], shard_index: int, num_shards: int) -> list[T]:
    """Items ``shard_index, shard_index + num_shards, ...`` of ``items`` (in their order)."""
    check_shard(shard_index, num_shards)
    return list(items[shard_index::num_shards])


def fingerprint(*parts: object) -> str:
    """sha256 of ``parts`` as JSON: equal for two shards exactly when their inputs and params are."""
    return json_sha256(parts)


def write_record(root: Path, stage: str, shard_index: int, num_shards: int, fingerprint: str, payload: dict) -> Path:
    """Write the JSON record of one shard's part (written last: a part without it is unfinished)."""
    path = contract.shard_record(root, stage, shard_index, num_shards)
    contract.write_json(path, {"stage": stage, "shard_index": shard_index, "num_shards": num_shards,
                               "fingerprint": fingerprint, **payload})
    return path


def read_records(root: Path, stage: str, num_shards: int, fingerprint: str | None = None,
                 shard_command: str = "") -> list[dict]:
    """The records of shards ``0 .. num_shards - 1`` of ``stage`` in ``root``, in shard order.

    Raises :class:`ShardError` when one is missing, when parts of another number of shards are
    there, or when the parts were written from other inputs or params than each other (or than
    ``fingerprint``, this merge's own, when given).
    """
    if num_shards < 2:
        raise ShardError(f"merging needs --num-shards >= 2 (the number the shards ran with), got {num_shards}")
    pattern = re.compile(rf"{re.escape(stage)}-part-shard-(\d{{5}})-of-(\d{{5}})\.json")
    found: dict[int, set[int]] = {}
    for path in Path(root).glob(f"{stage}-part-shard-*.json") if Path(root).is_dir() else []:
        match = pattern.fullmatch(path.name)
        if match:
            found.setdefault(int(match[2]), set()).add(int(match[1]))
    others = sorted(n for n in found if n != num_shards)
    if others:
        raise ShardError(f"{root} holds {stage} parts of {', '.join(map(str, others))} shards, this merge is of "
                         f"{num_shards}: remove the stale parts (or merge with the --num-shards they ran with)")
    missing = sorted(set(range(num_shards)) - found.get(num_shards, set()))
    if missing:
        hint = f" (run {shard_command} --shard-index I --num-shards {num_shards} for each)" if shard_command else ""
        raise ShardError(f"{root} lacks {stage} shard(s) {', '.join(map(str, missing))} of {num_shards}: "
                         f"not run, still running or failed{hint}")
    records = []
    for index in range(num_shards):
        path = contract.shard_record(root, stage, index, num_shards)
        record = json.loads(path.read_text())
        if record.get(contract.VERSION_KEY) != contract.SCHEMA_VERSION:
            raise ShardError(f"{path} has schema version {record.get(contract.VERSION_KEY)}, this hrp-pipeline "
                             f"writes {contract.SCHEMA_VERSION}: re-run that shard")
        if (record.get("stage"), record.get("shard_index"), record.get("num_shards")) != (stage, index, num_shards):
            raise ShardError(f"{path} is not what its name says (stage {record.get('stage')!r}, shard "
                             f"{record.get('shard_index')} of {record.get('num_shards')})")
        records.append(record)
    prints = {r["fingerprint"] for r in records}
    if len(prints) > 1 or (fingerprint is not None and prints != {fingerprint}):
        odd = [r["shard_index"] for r in records if r["fingerprint"] != (fingerprint or records[0]["fingerprint"])]
        against = "this merge's inputs and params" if fingerprint is not None else "shard 0"
        raise ShardError(f"{stage} shard(s) {', '.join(map(str, odd))} in {root} were run on other inputs or params "
                         f"than {against}: re-run them (or the merge) with the same params and inputs")
    return records


def check_partition(ids_by_shard: Iterable[Iterable[str]], expected: Sequence[str], what: str = "clip") -> None:
    """Every id of ``expected`` in exactly one shard, and no other id (:class:`ShardError` otherwise)."""
    seen: dict[str, int] = {}
    for shard, ids in enumerate(ids_by_shard):
        for item in ids:
            if item in seen:
                raise ShardError(f"{what} {item!r} is in shards {seen[item]} and {shard}: duplicate parts")
            seen[item] = shard
    missing = [item for item in expected if item not in seen]
    extra = sorted(set(seen) - set(expected))
    if missing or extra:
        raise ShardError(f"the shards do not cover the {what}s exactly: missing {missing[:5]}, unknown {extra[:5]}")

