"""Evaluation rollouts: any agent (a trained policy, or the scripted expert) through one harness.

An episode starts from ``env.reset(seed)`` and ends at the first success or at the horizon
(500); its result is whether it succeeded. Running the scripted expert through this same code
scores about 100%, which validates the harness itself.

Batched (:func:`run_episodes`, for agents with ``act_batch`` such as
:class:`~hrp_pipeline.policy.policy.BCPolicy`): several envs of one task step together, and the
agent acts on all their observations in one call (one encoder batch instead of one frame at a
time). Each env runs the next start from the queue as soon as its episode ends. Every episode
draws its actions from its own generator, seeded by its start, and the agent's actions do not
depend on the batch, so the outcomes are the same for any number of envs, workers or order.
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


class BatchAgent(Protocol):
    def act_batch(self, observations: list[dict], generators: list) -> np.ndarray:
        """``(n, action_dim)`` actions; row ``i`` depends only on ``observations[i]`` and draws
        from ``generators[i]``."""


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


def run_episodes(envs: list, agent: BatchAgent, starts: list[int], horizon: int = HORIZON,
                 record_first: bool = False) -> list[EpisodeResult]:
    """One episode per start, ``len(envs)`` at a time (envs of one task, stepping in lockstep).

    Episode ``i`` draws from ``torch.Generator().manual_seed(starts[i])`` (what
    :meth:`BCPolicy.reset` seeds for a single episode). Results come in the order of ``starts``.
    """
    import torch

    if not envs:
        raise ValueError("run_episodes needs at least one env")
    results: list[EpisodeResult | None] = [None] * len(starts)
    queue = list(range(len(starts)))[::-1]
    live: dict[int, dict] = {}

    def begin(slot: int) -> None:
        i = queue.pop()
        obs = envs[slot].reset(seed=starts[i])
        live[slot] = {"i": i, "obs": obs, "steps": 0, "generator": torch.Generator().manual_seed(int(starts[i])),
                      "frames": [obs["image"]] if record_first and i == 0 else None}

    for slot in range(min(len(envs), len(starts))):
        begin(slot)
    while live:
        slots = sorted(live)
        actions = agent.act_batch([live[k]["obs"] for k in slots], [live[k]["generator"] for k in slots])
        for slot, action in zip(slots, actions, strict=True):
            episode = live[slot]
            obs, _, success, truncated, _ = envs[slot].step(action)
            episode["obs"] = obs
            episode["steps"] += 1
            if episode["frames"] is not None:
                episode["frames"].append(obs["image"])
            if success or truncated or episode["steps"] >= horizon:
                results[episode["i"]] = EpisodeResult(starts[episode["i"]], bool(success), episode["steps"],
                                                      episode["frames"] or [])
                del live[slot]
                if queue:
                    begin(slot)
    return results  # type: ignore[return-value]


def eval_starts(seed: int, episodes: int, stream: int = 0) -> list[int]:
    """Reset seeds of the evaluation episodes: fixed by ``seed`` (``sim.seed``), one stream per
    policy seed, disjoint from the demos' episodes."""
    base = episode_seed(seed + EVAL_SEED_OFFSET, stream) if stream else seed + EVAL_SEED_OFFSET
    return [episode_seed(base, i) for i in range(episodes)]


def close_envs(envs: list) -> None:
    """Close envs and collect them, so that the next env in this process renders (docs/reference.md section 8)."""
    for env in envs:
        env.close()
    envs.clear()
    gc.collect()


def evaluate(task: str, agent: Agent, episodes: int, seed: int, image_size: int, camera: str,
             record_first: bool = False, stream: int = 0, batch_size: int = 1) -> list[EpisodeResult]:
    """``episodes`` rollouts of ``agent`` from :func:`eval_starts`: ``batch_size`` envs stepping
    together for an agent with ``act_batch`` (:func:`run_episodes`), else one env, one episode
    after another. An agent without ``image_size`` needs (``needs_image`` False) gets envs that
    do not render."""
    starts = eval_starts(seed, episodes, stream)
    batched = hasattr(agent, "act_batch")
    count = min(batch_size, episodes) if batched else 1
    render = getattr(agent, "needs_image", True)
    envs = [make_env(task, seed=seed, image_size=image_size, camera=camera, render=render) for _ in range(count)]
    try:
        if batched:
            return run_episodes(envs, agent, starts, record_first=record_first)
        return [run_episode(envs[0], agent, start, record=record_first and i == 0) for i, start in enumerate(starts)]
    finally:
        close_envs(envs)


def success_stats(successes: list[bool]) -> dict:
    """Mean success and its standard error (sample std / sqrt(n)), as the paper reports."""
    x = np.asarray(successes, float)
    n = len(x)
    stderr = float(x.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0
    return {"mean": float(x.mean()) if n else 0.0, "stderr": stderr, "n": n}
