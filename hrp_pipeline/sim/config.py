"""Typed params of the robot-side stages (the ``sim`` section and the top-level ``seeds``)."""

from __future__ import annotations

from typing import Annotated, ClassVar

from hrp_pipeline.config import Params, all_of, at_least, from_mapping, one_of, section, within
from hrp_pipeline.references import REFERENCES
from hrp_pipeline.sim.metaworld_env import ADDED_CAMERAS, HORIZON, STOCK_CAMERAS, TASKS


@section
class SimConfig:
    tasks: Annotated[tuple[str, ...], all_of(TASKS)] = TASKS
    camera: Annotated[str, one_of((*(c.name for c in ADDED_CAMERAS), *STOCK_CAMERAS))] = "top_cap2"
    image_size: Annotated[int, at_least(1)] = 128  # rendered frames (square)
    demos_per_task: Annotated[int, at_least(1)] = 10
    eval_episodes: Annotated[int, at_least(1)] = 10
    eval_batch: Annotated[int, at_least(1)] = 8  # envs stepping together in each evaluation worker (outcomes do not depend on it)
    #: Steps an evaluation episode may take before it counts as a failure: MetaWorld's
    #: max_path_length, 500 (CortexBench's protocol); lower for quick looks (it changes the success rates).
    horizon: Annotated[int, within(1, HORIZON, low_open=False)] = HORIZON
    references: Annotated[tuple[str, ...], all_of(REFERENCES)] = ("proprio", "pose")  # reference policies evaluated beside base and HRP
    seed: Annotated[int, at_least(0)] = 0
    workers: Annotated[int, at_least(1)] = 2

    #: What each stage reads (dvc.yaml lists exactly these).
    DEMOS_PARAMS: ClassVar[tuple[str, ...]] = ("sim.tasks", "sim.camera", "sim.image_size", "sim.demos_per_task",
                                               "sim.seed", "sim.workers")
    EVAL_PARAMS: ClassVar[tuple[str, ...]] = ("sim.tasks", "sim.camera", "sim.image_size", "sim.eval_episodes",
                                              "sim.eval_batch", "sim.horizon", "sim.references", "sim.seed",
                                              "sim.workers", "seeds")
    REFERENCES: ClassVar[tuple[str, ...]] = REFERENCES

    @classmethod
    def from_params(cls, params: Params) -> SimConfig:
        return from_mapping(cls, params.part("sim"), "sim")

