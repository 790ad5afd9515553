"""Typed params of the robot-side stages (the ``sim`` section and the top-level ``seeds``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from hrp_pipeline.config import ConfigError, from_mapping
from hrp_pipeline.sim.metaworld_env import TASKS


@dataclass(frozen=True)
class SimConfig:
    tasks: tuple[str, ...] = TASKS
    camera: str = "top_cap2"
    image_size: int = 128  # rendered frames (square)
    demos_per_task: int = 10
    eval_episodes: int = 10
    eval_batch: int = 8  # envs stepping together in each evaluation worker (outcomes do not depend on it)
    references: tuple[str, ...] = ("proprio", "pose")  # reference policies evaluated beside base and HRP
    seed: int = 0
    workers: int = 2

    #: What each stage reads (dvc.yaml lists exactly these).
    DEMOS_PARAMS: ClassVar[tuple[str, ...]] = ("sim.tasks", "sim.camera", "sim.image_size", "sim.demos_per_task",
                                               "sim.seed", "sim.workers")
    EVAL_PARAMS: ClassVar[tuple[str, ...]] = ("sim.tasks", "sim.camera", "sim.image_size", "sim.eval_episodes",
                                              "sim.eval_batch", "sim.references", "sim.seed", "sim.workers",
                                              "seeds")
    #: Reference policies (hrp_pipeline.policy.train.REFERENCES; not imported: no torch here).
    REFERENCES: ClassVar[tuple[str, ...]] = ("proprio", "random", "pose")

    def __post_init__(self) -> None:
        unknown = [t for t in self.tasks if t not in TASKS]
        if unknown or not self.tasks:
            raise ValueError(f"tasks must be a non-empty list of {', '.join(TASKS)}; unknown: {unknown}")
        unknown = [r for r in self.references if r not in self.REFERENCES]
        if unknown or len(set(self.references)) != len(self.references):
            raise ValueError(f"references must be distinct names of {', '.join(self.REFERENCES)}, got "
                             f"{list(self.references)}")
        for name in ("image_size", "demos_per_task", "eval_episodes", "eval_batch", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> SimConfig:
        return from_mapping(cls, params.get("sim"), "sim")


def seeds_from_params(params: dict[str, Any]) -> tuple[int, ...]:
    """The top-level ``seeds``: one policy per (encoder, task, seed), each evaluated on its own
    starts. A non-empty list of distinct non-negative integers (default ``[0]``)."""
    seeds = params.get("seeds", [0])
    if (not isinstance(seeds, list) or not seeds or len(set(seeds)) != len(seeds)
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
        raise ConfigError(f"seeds must be a non-empty list of distinct non-negative integers, got {seeds!r}")
    return tuple(seeds)
