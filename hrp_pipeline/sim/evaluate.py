"""Evaluation rollouts: any agent (a trained policy, or the scripted expert) through one harness.

An episode starts from ``env.reset(seed)`` and ends at the first success or at the horizon
(500); its result is whether it succeeded. Running the scripted expert through this same code
scores about 100%, which validates the harness itself.
"""

from __future__ import annotations

import gc
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from hrp_pipeline.sim.experts import episode_seed, expert_policy
from hrp_pipeline.sim.metaworld_env import HORIZON, make_env

#: Evaluation seeds are drawn from another stream than the demos' (which use ``seed``).
EVAL_SEED_OFFSET = 1_000_003


class Agent(Protocol):
    def reset(self, seed: int | None = None) -> None:
        """Start an episode; ``seed`` (the episode's start seed) seeds any random draws of
        :meth:`act`, so an episode's outcome does not depend on which process or order runs it."""


    def act(self, obs: dict) -> np.ndarray: ...


class ExpertAgent:
    """The scripted MetaWorld expert, acting on the full state (a harness check)."""

    def __init__(self, task: str) -> None:
        self.policy = expert_policy(task)

    def reset(self, seed: int | None = None) -> None:
        pass  # deterministic

    def act(self, obs: dict) -> np.ndarray:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the experts warn about their own gains
            return np.clip(self.policy.get_action(obs["state"]), -1, 1).astype(np.float32)


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    steps: int
    frames: list[np.ndarray] = field(default_factory=list)


def run_episode(env, agent: Agent, seed: int, horizon: int = HORIZON, record: bool = False) -> EpisodeResult:
    obs = env.reset(seed=seed)
    agent.reset(seed=seed)
    frames = [obs["image"]] if record else []
    for step in range(1, horizon + 1):
        obs, _, success, truncated, _ = env.step(agent.act(obs))
        if record:
            frames.append(obs["image"])
        if success:
            return EpisodeResult(seed, True, step, frames)
        if truncated:
            break
    return EpisodeResult(seed, False, step, frames)


def eval_starts(seed: int, episodes: int, stream: int = 0) -> list[int]:
    """Reset seeds of the evaluation episodes: fixed by ``seed`` (``sim.seed``), one stream per
    policy seed, disjoint from the demos' episodes."""
    base = episode_seed(seed + EVAL_SEED_OFFSET, stream) if stream else seed + EVAL_SEED_OFFSET
    return [episode_seed(base, i) for i in range(episodes)]


def evaluate(task: str, agent: Agent, episodes: int, seed: int, image_size: int, camera: str,
             record_first: bool = False, stream: int = 0) -> list[EpisodeResult]:
    """``episodes`` rollouts of ``agent`` from :func:`eval_starts`, in one rendering env."""
    env = make_env(task, seed=seed, image_size=image_size, camera=camera)
    try:
        return [run_episode(env, agent, start, record=record_first and i == 0)
                for i, start in enumerate(eval_starts(seed, episodes, stream))]
    finally:
        env.close()
        del env
        gc.collect()  # the next env in this process must not render black frames (REFERENCE.md 8)


def success_stats(successes: list[bool]) -> dict:
    """Mean success and its standard error (sample std / sqrt(n)), as the paper reports."""
    x = np.asarray(successes, float)
    n = len(x)
    stderr = float(x.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0
    return {"mean": float(x.mean()) if n else 0.0, "stderr": stderr, "n": n}
