"""Per-clip work in a pool of worker processes, with a progress bar."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

import cv2
import torch
from threadpoolctl import threadpool_limits
from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")


def _single_threaded(initializer: Callable[..., None] | None, *initargs: Any) -> None:
    # The pool provides the parallelism; OpenCV's and BLAS's own threads would oversubscribe the cores.
    cv2.setNumThreads(1)
    threadpool_limits(limits=1)
    torch.set_num_threads(1)
    if initializer is not None:
        initializer(*initargs)


def map_in_workers(
    fn: Callable[[T], R],
    items: Sequence[T],
    workers: int,
    desc: str,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
    unit: str = "clip",
) -> Iterator[R]:
    """``fn`` over ``items`` in input order: inline for one worker or item, else in a pool.

    Workers are spawned, not forked: the parent holds Zarr's I/O thread, which a forked child
    must not inherit. ``initializer(*initargs)`` runs once per worker (and once inline).
    ``fn`` and ``initializer`` must be module-level functions (picklable).
    """
    if workers <= 1 or len(items) <= 1:
        if initializer is not None:
            initializer(*initargs)
        for item in tqdm(items, desc=desc, unit=unit):
            yield fn(item)
        return
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(items)), mp_context=context,
                             initializer=_single_threaded, initargs=(initializer, *initargs)) as pool:
        yield from tqdm(pool.map(fn, items), total=len(items), desc=desc, unit=unit)
