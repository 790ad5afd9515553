"""Per-item work in a pool of worker processes, with a progress bar; the one place that hands a
stage's config to its worker processes (``context``: sent once to each worker, passed to every call)."""

from __future__ import annotations

import functools
import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

from tqdm import tqdm

from hrp_pipeline import threads as threads_

T = TypeVar("T")
R = TypeVar("R")


_NO_CONTEXT = object()  # map_in_workers' default: fn takes the item alone (never sent to a worker)
#: This worker process's context (set once per worker by :func:`_start_worker`).
_CONTEXT: list = [None]


def _start_worker(context: Any, threads: int, initializer: Callable[..., None] | None, *initargs: Any) -> None:
    # The pool's workers share the cores: each computes with its share (threads.for_workers).
    threads_.apply(threads)
    if initializer is not None:
        initializer(*initargs)
    _CONTEXT[0] = context


def _call(fn: Callable, with_context: bool, item: Any) -> Any:
    return fn(_CONTEXT[0], item) if with_context else fn(item)


def map_in_workers(
    fn: Callable[[T], R],
    items: Sequence[T],
    workers: int,
    desc: str,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
    unit: str = "clip",
    context: Any = _NO_CONTEXT,
) -> Iterator[R]:
    """``fn`` over ``items`` in input order: inline for one worker or item, else in a pool.

    ``context`` (any picklable object, e.g. the stage's config and input paths) reaches each
    worker once and every call as ``fn(context, item)``; without it, ``fn(item)``. A context
    opens what it needs lazily (a ``functools.cached_property``), in the worker that uses it.
    Workers are spawned, not forked: the parent holds Zarr's I/O thread, which a forked child
    must not inherit. ``initializer(*initargs)`` runs once per worker (and once inline), for
    process-wide settings. ``fn`` and ``initializer`` must be module-level functions (picklable).
    Each worker computes with its share of the cores (:func:`hrp_pipeline.threads.for_workers`).
    """
    if workers <= 1 or len(items) <= 1:
        if initializer is not None:
            initializer(*initargs)
        for item in tqdm(items, desc=desc, unit=unit):
            yield fn(item) if context is _NO_CONTEXT else fn(context, item)
        return
    mp_context = multiprocessing.get_context("spawn")
    size = min(workers, len(items))
    with ProcessPoolExecutor(max_workers=size, mp_context=mp_context, initializer=_start_worker,
                             initargs=(None if context is _NO_CONTEXT else context, threads_.for_workers(size),
                                       initializer, *initargs)) as pool:
        call = functools.partial(_call, fn, context is not _NO_CONTEXT)
        yield from tqdm(pool.map(call, items), total=len(items), desc=desc, unit=unit)


def map_long_first(
    fn: Callable[[T], R],
    items: Sequence[T],
    long: Callable[[T], bool],
    workers: int,
    desc: str,
    **kwargs: Any,
) -> Iterator[tuple[int, R]]:
    """:func:`map_in_workers` with the items ``long`` marks started before the others (each group in
    its input order): ``(index in items, result)`` pairs, in the order the items were started, each
    as soon as it and those started before it are done. A pool's wall time is then not one long item
    started last while the other workers idle: short items fill the workers' last minutes."""
    order = sorted(range(len(items)), key=lambda i: not long(items[i]))
    yield from zip(order, map_in_workers(fn, [items[i] for i in order], workers, desc, **kwargs), strict=True)
