"""The one runner of the per-clip stages (ingest, detect, extract): list the items, map the stage's
per-item function over worker processes or one shard of a job array, write a shard's part and its
record, merge the parts, fingerprint the inputs. A stage gives only what is its own
(:class:`PerClipStage`); how shards are named, recorded and checked is in :mod:`hrp_pipeline.shards`.

A single run writes the stage's output from every item's result (:meth:`PerClipStage.write`).
A shard run (``--shard-index I --num-shards N``) maps every N-th item and writes its part
(:meth:`PerClipStage.write_part`) and a record naming its items. ``--merge`` reads the records
(every part there, of this run's inputs and params, each item in exactly one), reads the parts'
results back in item order (:meth:`PerClipStage.read_part`) and writes them as the single run does:
the same bytes, whatever the number of shards.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar

from hrp_pipeline import atomic, parallel, shards

Item = TypeVar("Item")
Result = TypeVar("Result")


class PerClipStage(ABC, Generic[Item, Result]):
    """What one per-clip stage is made of; :func:`run` does the rest."""

    #: The stage's name: its records' and its command's (``hrp-pipeline <name>``).
    name: ClassVar[str]
    #: What an item is, for progress bars and messages.
    unit: ClassVar[str] = "clip"

    def __init__(self, root: Path, workers: int) -> None:
        self.root, self.workers = Path(root), workers

    @abstractmethod
    def items(self) -> Sequence[Item]:
        """Every item of the run, in the order of the output."""

    @abstractmethod
    def item_id(self, item: Item) -> str:
        """An item's id in the records (unique in the run)."""

    @abstractmethod
    def fingerprint(self) -> tuple:
        """The run's inputs and params (JSON-able): shards and their merge must agree on them."""

    def describe(self, items: Sequence[Item]) -> str:
        """The progress bar's text for mapping ``items``."""
        return f"{self.name}: {len(items)} {self.unit}s"

    def context(self) -> Any:
        """What every worker process gets once (:func:`hrp_pipeline.parallel.map_in_workers`)."""
        return None

    def job(self, item: Item) -> Any:
        """What the worker function gets for ``item`` (default: the item)."""
        return item

    #: The per-item function ``work(context, job) -> result``, a module-level function (picklable).
    work: ClassVar[Any]

    def pending(self, items: Sequence[Item]) -> Sequence[Item]:
        """The items whose work must be done (default: all; a stage with a cache: its misses)."""
        return items

    def collect(self, items: Sequence[Item], done: Iterator[Any]) -> Iterable[Result]:
        """Every item's result from the work ``done`` on :meth:`pending`'s items (default: that work's
        results; a stage with a cache reads every item from it once ``done`` is consumed)."""
        return done

    def process(self, items: Sequence[Item]) -> Iterable[Result]:
        """Every item's result, in order: ``work`` on the pending items in ``workers`` processes."""
        todo = self.pending(items)
        done = parallel.map_in_workers(type(self).work, [self.job(item) for item in todo], self.workers,
                                       self.describe(todo), unit=self.unit, context=self.context())
        return self.collect(items, done)

    @abstractmethod
    def write(self, items: Sequence[Item], results: Iterable[Result]) -> Any:
        """The single run's output from every item's result (``results``: in item order, possibly
        lazy), atomically; returns the run's summary."""

    @abstractmethod
    def write_part(self, shard_index: int, num_shards: int, items: Sequence[Item],
                   results: Iterable[Result]) -> tuple[dict, Any]:
        """This shard's part in :attr:`root`; returns the record's payload and the shard's summary."""

    @abstractmethod
    def read_part(self, record: dict, num_shards: int) -> Iterable[Result]:
        """The results of the items of ``record``'s part, in its order (possibly lazy)."""


def run(stage: PerClipStage, shard_index: int = 0, num_shards: int = 1, merge: bool = False) -> Any:
    """``stage`` as a single run, one shard of ``num_shards``, or the merge of their parts; the summary.

    Raises :class:`~hrp_pipeline.shards.ShardError` for a bad shard index, or when a merge finds a
    part missing, duplicated, stale or of other inputs or params.
    """
    shards.check_shard(shard_index, num_shards)
    atomic.check_output_folder(stage.root, f"the {stage.name} output")  # before any work
    items = stage.items()
    fingerprint = shards.fingerprint(stage.name, *stage.fingerprint())
    if merge:
        records = shards.read_records(stage.root, stage.name, num_shards, fingerprint, f"hrp-pipeline {stage.name}")
        shards.check_partition([r["item_ids"] for r in records], [stage.item_id(i) for i in items], stage.unit)
        return stage.write(items, _in_item_order(stage, items, records, num_shards))
    mine = shards.shard_of(items, shard_index, num_shards)
    if num_shards == 1:
        return stage.write(mine, stage.process(mine))
    payload, summary = stage.write_part(shard_index, num_shards, mine, stage.process(mine))
    shards.write_record(stage.root, stage.name, shard_index, num_shards, fingerprint,
                        {"item_ids": [stage.item_id(i) for i in mine], **payload})
    return summary


def _in_item_order(stage: PerClipStage, items: Sequence, records: list[dict], num_shards: int) -> Iterator:
    """The parts' results in the run's item order, each part read as its turn comes."""
    readers = {r["shard_index"]: iter(stage.read_part(r, num_shards)) for r in records}
    shard_of_item = {item_id: r["shard_index"] for r in records for item_id in r["item_ids"]}
    for item in items:
        yield next(readers[shard_of_item[stage.item_id(item)]])
