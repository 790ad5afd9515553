"""How many threads a process computes with: the cores it may use, shared by the jobs beside it.

The top-level param ``threads`` takes ``auto`` (the default) or a number. ``auto`` is the cores
this process may use (its CPU affinity: taskset, cpusets, a cluster's allocation; and a cgroup
CPU quota such as ``docker --cpus``) divided by the jobs that share them: the worker processes of
the stage's own pool (``*.workers``) and, set by hand, ``HRP_PIPELINE_JOBS`` for jobs the
pipeline cannot see (``dvc queue start -j 2``: export ``HRP_PIPELINE_JOBS=2``). A number is
taken as it is, never above the cores. Each stage sets its process's threads once
(:func:`configure`); its worker processes get theirs from :func:`for_workers`. The choice is
set for torch (intra-op), OpenCV and the BLAS/OpenMP pools numpy and scikit-learn use.

On a shared CPU the threads of one step wait for each other at every parallel region; libgomp's
default spin before a waiting thread sleeps (300,000 spins) lets them spin on a core another
process needs, and a 2-thread MAE step beside one competing process ran 4-12x slower than alone.
Sleeping at once (``OMP_WAIT_POLICY=PASSIVE``, :data:`BUSY_WAIT_POLICY`) keeps it below the
2.5x target (1.8-1.9x of its time alone with libgomp's default), better than a short spin
(``GOMP_SPINCOUNT`` 3,000: 2.1-2.6x; 300: 2.1x), but alone it costs about as much as that
spin (1.7-1.9x). So every command, when it starts and before torch loads, looks at the machine
(:func:`openmp_defaults`): busy with other work (or ``HRP_PIPELINE_JOBS`` > 1), it sets
``OMP_WAIT_POLICY=PASSIVE``; quiet, it leaves libgomp's default; a ``GOMP_SPINCOUNT`` or
``OMP_WAIT_POLICY`` of the user's own is kept. Waiting changes no result, only time. Measured in
docs/experiments.md, "Threads".

    >>> resolve_threads("auto", jobs=2, cores=16)
    8
    >>> resolve_threads("auto", jobs=4, cores=2)
    1
    >>> resolve_threads(8, jobs=1, cores=2)
    2
"""

from __future__ import annotations

import math
import os
from pathlib import Path

__all__ = ["AUTO", "BUSY_WAIT_POLICY", "JOBS_ENV", "apply", "available_cores", "check_threads", "configure",
           "for_workers", "openmp_defaults", "resolve_threads"]

AUTO = "auto"
#: Jobs beside this one that share the machine's cores and that the pipeline cannot see.
JOBS_ENV = "HRP_PIPELINE_JOBS"

#: OpenMP's waiting on a busy machine: a waiting thread sleeps at once. Beside one competing
#: process on 2 cores, the 2-thread MAE step took 1.8-1.9x its time alone (libgomp's default,
#: quiet), against 2.1-2.6x with 3,000 spins and 4-12x with libgomp's 300,000.
BUSY_WAIT_POLICY = "PASSIVE"
#: Cores of other work (over a short look at /proc/stat) from which the machine counts as busy.
BUSY_CORES = 0.5

#: This process's ``threads`` param, as :func:`configure` set it (the pool's workers follow it).
_SETTING: list = [AUTO]


def busy_cores(seconds: float = 0.1, stat: Path = Path("/proc/stat")) -> float:
    """Cores busy with work other than this (sleeping) process over ``seconds``; 0.0 where
    /proc/stat cannot be read."""
    import time

    def sample() -> tuple[int, int]:
        fields = [int(v) for v in stat.read_text().splitlines()[0].split()[1:]]
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
        return sum(fields[:8]) - idle, sum(fields[:8])  # (busy, total), guest time is in user
    try:
        busy0, total0 = sample()
        time.sleep(seconds)
        busy1, total1 = sample()
    except (OSError, ValueError, IndexError):
        return 0.0
    cores = os.cpu_count() or 1
    return cores * (busy1 - busy0) / max(1, total1 - total0)


def openmp_defaults(environ=os.environ, busy: float | None = None) -> None:
    """Before torch (and its libgomp) loads: OpenMP threads that sleep at once when waiting
    (:data:`BUSY_WAIT_POLICY`) when the machine is busy with other work (``busy`` cores, default
    :func:`busy_cores`) or shared by ``HRP_PIPELINE_JOBS`` > 1 jobs; libgomp's default when
    quiet; the user's own ``GOMP_SPINCOUNT`` or ``OMP_WAIT_POLICY`` kept."""
    if "GOMP_SPINCOUNT" in environ or "OMP_WAIT_POLICY" in environ:
        return
    shared = environ.get(JOBS_ENV, "").strip() not in ("", "0", "1")
    if shared or (busy_cores() if busy is None else busy) >= BUSY_CORES:
        environ["OMP_WAIT_POLICY"] = BUSY_WAIT_POLICY


def check_threads(value: int | str) -> None:
    """Raise ``ValueError`` unless ``value`` is ``"auto"`` or a positive integer (the param's own
    check, ``config.THREADS``)."""
    from hrp_pipeline.config import THREADS

    THREADS("threads", value)


def _cgroup_quota(root: Path = Path("/sys/fs/cgroup")) -> float | None:
    """The cgroup v2 CPU quota in cores (``cpu.max``: ``"200000 100000"`` is 2), None without one."""
    try:
        quota, period = (root / "cpu.max").read_text().split()[:2]
    except (OSError, ValueError):
        return None
    return None if quota == "max" else int(quota) / int(period)


def available_cores() -> int:
    """The cores this process may use: its CPU affinity, within a cgroup CPU quota if there is one."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    quota = _cgroup_quota()
    if quota is not None:
        cores = min(cores, max(1, math.floor(quota)))
    return max(1, cores)


def _outside_jobs() -> int:
    value = os.environ.get(JOBS_ENV, "").strip()
    if not value:
        return 1
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"{JOBS_ENV} must be a positive integer (jobs sharing this machine), got {value!r}")
    return int(value)


def resolve_threads(setting: int | str, jobs: int = 1, cores: int | None = None) -> int:
    """Threads for one of ``jobs`` processes that share ``cores`` (default: :func:`available_cores`
    and ``HRP_PIPELINE_JOBS``): ``auto`` is ``cores // jobs``, a number is itself, each at least 1
    and at most ``cores``."""
    check_threads(setting)
    if cores is None:
        cores, jobs = available_cores(), jobs * _outside_jobs()
    if setting == AUTO:
        return max(1, cores // max(1, jobs))
    return max(1, min(int(setting), cores))


def apply(threads: int) -> None:
    """Compute with ``threads`` threads in this process: torch, OpenCV and the BLAS/OpenMP pools.

    torch is set directly where it is loaded; where it is not, through ``OMP_NUM_THREADS``, which
    its OpenMP runtime reads when it loads: a worker that never needs torch (ingest, classical
    detect, extract, demos) does not pay its import (about 1.3 s of CPU per worker).
    """
    import sys

    import cv2
    from threadpoolctl import threadpool_limits

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
    else:
        os.environ["OMP_NUM_THREADS"] = str(threads)
    cv2.setNumThreads(threads)
    threadpool_limits(limits=threads)


def configure(setting: int | str = AUTO) -> int:
    """Set this process's threads from the ``threads`` param (a stage calls this once, at its
    start) and remember the setting for the stage's worker pools; returns the number."""
    threads = resolve_threads(setting)
    _SETTING[0] = setting
    apply(threads)
    return threads


def for_workers(pool_size: int) -> int:
    """Threads for each of ``pool_size`` worker processes of this process's stage."""
    return resolve_threads(_SETTING[0], jobs=pool_size)
