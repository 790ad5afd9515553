"""Scripted expert demos: MetaWorld's own policies, rolled out in a rendering :class:`SimEnv`.

The experts in ``metaworld.policies`` read the full 39-d state vector (hand, gripper, object
poses, the previous frame's copy of those, goal position), which is why the env is
goal-observable. Their actions may exceed [-1, 1] (the env clips them); demos store and apply
the clipped action, so the data is exactly what the env executed.
"""

from __future__ import annotations

import gc
import warnings
from dataclasses import dataclass

import numpy as np
from metaworld.policies import ENV_POLICY_MAP
from metaworld.policies.policy import Policy

from hrp_pipeline.sim.metaworld_env import HORIZON, SimEnv, make_env

#: Steps recorded after the first success, so that demos show the task staying solved.
STEPS_AFTER_SUCCESS = 10


@dataclass(frozen=True)
class Episode:
    """One rollout: observation t (image, proprio, state) and the action taken from it, for t < T."""

    images: np.ndarray  # (T, S, S, 3) uint8 RGB
    proprio: np.ndarray  # (T, 4) float32
    actions: np.ndarray  # (T, A) float32, in [-1, 1]
    success: bool
    success_step: int | None  # the first t whose action made the env report success
    seed: int  # env.reset(seed) reproduces the episode
    states: np.ndarray | None = None  # (T, 39) float64 MetaWorld states (hrp_pipeline.sim.state)

    def __post_init__(self) -> None:
        t = len(self.actions)
        if not (len(self.images) == len(self.proprio) == t) or (self.states is not None and len(self.states) != t):
            lengths = f"{len(self.images)}, {len(self.proprio)}, {t}"
            raise ValueError(f"images, proprio and actions differ in length: {lengths}")
        if self.success != (self.success_step is not None):
            raise ValueError(f"success={self.success} but success_step={self.success_step}")

    def __len__(self) -> int:
        return len(self.actions)


def expert_policy(task: str) -> Policy:
    """The scripted expert that MetaWorld ships for ``task`` (e.g. ``SawyerAssemblyV3Policy``)."""
    if task not in ENV_POLICY_MAP:
        raise ValueError(f"no MetaWorld expert policy for {task!r}")
    return ENV_POLICY_MAP[task]()


def episode_seed(base_seed: int, index: int) -> int:
    """Seed of the ``index``-th attempt of a collection seeded with ``base_seed``.

    Derived through :class:`numpy.random.SeedSequence`, so collections with different base seeds
    do not share episodes (``base_seed + index`` would).
    """
    return int(np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1)[0])


def rollout_expert(
    env: SimEnv, seed: int, max_steps: int = HORIZON, steps_after_success: int = STEPS_AFTER_SUCCESS
) -> Episode:
    """Run the task's expert from ``env.reset(seed)`` until ``steps_after_success`` steps after
    the first success, or ``max_steps`` (at most the env's horizon)."""
    policy = expert_policy(env.task)
    max_steps = min(max_steps, env.max_episode_steps)
    obs = env.reset(seed=seed)
    images, proprio, actions, states = [], [], [], []
    success_step = None
    with warnings.catch_warnings():
        # The experts' proportional controllers warn whenever they saturate; it is expected.
        warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
        for t in range(max_steps):
            action = np.clip(policy.get_action(obs["state"]), -1.0, 1.0).astype(np.float32)
            images.append(obs["image"])
            proprio.append(obs["proprio"])
            states.append(obs["state"])
            actions.append(action)
            obs, _, success, truncated, _ = env.step(action)
            if success and success_step is None:
                success_step = t
            if truncated or (success_step is not None and t - success_step >= steps_after_success):
                break
    return Episode(
        images=np.stack(images),
        proprio=np.stack(proprio),
        actions=np.stack(actions),
        success=success_step is not None,
        success_step=success_step,
        seed=int(seed),
        states=np.stack(states),
    )


def collect_demos(
    task: str,
    n: int,
    image_size: int = 128,
    camera: str = "top_cap2",
    seed: int = 0,
    max_attempts: int | None = None,
) -> tuple[list[Episode], int]:
    """``n`` successful expert demos of ``task`` and the number of failed rollouts discarded.

    Attempt ``i`` uses :func:`episode_seed` ``(seed, i)``, so the result is fixed by ``seed``.
    Gives up with a RuntimeError after ``max_attempts`` rollouts (default ``2 * n + 10``).
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    max_attempts = 2 * n + 10 if max_attempts is None else max_attempts
    demos: list[Episode] = []
    attempts = 0
    env = make_env(task, seed=seed, image_size=image_size, camera=camera)
    try:
        while len(demos) < n:
            if attempts >= max_attempts:
                raise RuntimeError(
                    f"{task}: only {len(demos)} of {n} expert rollouts succeeded in {attempts} attempts"
                )
            episode = rollout_expert(env, episode_seed(seed, attempts))
            attempts += 1
            if episode.success:
                demos.append(episode)
    finally:
        env.close()
        del env
        gc.collect()
    return demos, attempts - len(demos)
