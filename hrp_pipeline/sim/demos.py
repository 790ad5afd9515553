"""The ``demos`` stage: scripted-expert demonstrations per task, into Zarr through the contract."""

from __future__ import annotations

import gc
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hrp_pipeline import contract
from hrp_pipeline.sim.config import SimConfig
from hrp_pipeline.sim.experts import collect_demos


def run_demos(config: SimConfig, out_dir: Path) -> dict:
    """``config.demos_per_task`` successful demos per task (failures discarded and counted)."""
    summary = {"tasks": {}}
    with contract.atomic_directory(Path(out_dir)) as tmp:
        for task in tqdm(config.tasks, desc="demos: expert rollouts", unit="task"):
            episodes, failed = collect_demos(task, config.demos_per_task, config.image_size, config.camera,
                                             config.seed)
            ends = np.cumsum([len(e) for e in episodes])
            contract.write_demos(
                contract.demos_path(tmp, task),
                np.concatenate([e.images for e in episodes]),
                np.concatenate([e.proprio for e in episodes]),
                np.concatenate([e.actions for e in episodes]),
                ends,
                {"task": task, "camera": config.camera, "image_size": config.image_size,
                 "seeds": [int(e.seed) for e in episodes], "success_steps": [int(e.success_step) for e in episodes],
                 "n_failed": int(failed)},
            )
            summary["tasks"][task] = {"episodes": len(episodes), "frames": int(ends[-1]), "failed": int(failed),
                                      "mean_length": float(np.mean([len(e) for e in episodes]))}
            del episodes
            gc.collect()  # one rendering env per process at a time (REFERENCE.md section 8)
        contract.write_json(Path(tmp) / "summary.json", summary)
    return summary
