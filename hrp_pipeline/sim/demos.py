"""The ``demos`` stage: scripted-expert demonstrations per task, into Zarr through the contract."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hrp_pipeline import atomic, contract, zarr_stores
from hrp_pipeline.parallel import map_in_workers
from hrp_pipeline.rendering import single_threaded_rasteriser
from hrp_pipeline.sim.config import SimConfig
from hrp_pipeline.sim.experts import collect_demos


def _collect(job: tuple[str, int, int, str, int]) -> tuple[str, list, int]:
    import hrp_pipeline  # noqa: F401  (headless GL before mujoco)

    task, n, image_size, camera, seed = job
    episodes, failed = collect_demos(task, n, image_size, camera, seed)
    return task, episodes, failed


def run_demos(config: SimConfig, out_dir: Path) -> dict:
    """``config.demos_per_task`` successful demos per task (failures discarded and counted), the
    tasks in ``config.workers`` processes (each task's demos are fixed by the seed: the same
    output for any number)."""
    summary = {"tasks": {}}
    jobs = [(task, config.demos_per_task, config.image_size, config.camera, config.seed) for task in config.tasks]
    with atomic.atomic_directory(Path(out_dir)) as tmp:
        for task, episodes, failed in map_in_workers(_collect, jobs, config.workers, "demos: expert rollouts",
                                                     single_threaded_rasteriser, unit="task"):
            ends = np.cumsum([len(e) for e in episodes])
            zarr_stores.write_demos(
                zarr_stores.demos_path(tmp, task),
                np.concatenate([e.images for e in episodes]),
                np.concatenate([e.proprio for e in episodes]),
                np.concatenate([e.actions for e in episodes]),
                ends,
                np.concatenate([e.states for e in episodes]),
                {"task": task, "camera": config.camera, "image_size": config.image_size,
                 "seeds": [int(e.seed) for e in episodes], "success_steps": [int(e.success_step) for e in episodes],
                 "n_failed": int(failed)},
            )
            summary["tasks"][task] = {"episodes": len(episodes), "frames": int(ends[-1]), "failed": int(failed),
                                      "mean_length": float(np.mean([len(e) for e in episodes]))}
            del episodes
        contract.write_json(Path(tmp) / "summary.json", summary)
    return summary
