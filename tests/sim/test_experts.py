"""Scripted experts: each of the five tasks is solved; demo collection is fixed by its seed."""

from __future__ import annotations

import gc

import hrp_pipeline  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
import numpy as np
import pytest

from hrp_pipeline.sim.experts import (
    STEPS_AFTER_SUCCESS,
    Episode,
    collect_demos,
    episode_seed,
    expert_policy,
    rollout_expert,
)
from hrp_pipeline.sim.metaworld_env import HORIZON, TASKS, make_env

pytestmark = pytest.mark.render


def test_expert_policy_names():
    assert type(expert_policy("assembly-v3")).__name__ == "SawyerAssemblyV3Policy"
    assert type(expert_policy("button-press-topdown-v3")).__name__ == "SawyerButtonPressTopdownV3Policy"
    with pytest.raises(ValueError, match="no MetaWorld expert"):
        expert_policy("cook-dinner-v3")


def test_episode_seeds_differ_between_base_seeds():
    seeds = {episode_seed(base, i) for base in range(3) for i in range(10)}
    assert len(seeds) == 30
    assert episode_seed(4, 2) == episode_seed(4, 2)


@pytest.mark.parametrize("task", TASKS)
def test_expert_solves_the_task(task):
    env = make_env(task, seed=0, image_size=64)
    try:
        episode = rollout_expert(env, seed=episode_seed(0, 0))
    finally:
        env.close()
        del env
        gc.collect()
    assert episode.success and episode.success_step < HORIZON
    assert len(episode) == episode.success_step + 1 + STEPS_AFTER_SUCCESS
    assert episode.images.shape == (len(episode), 64, 64, 3) and episode.images.dtype == np.uint8
    assert episode.proprio.shape == (len(episode), 4) and episode.proprio.dtype == np.float32
    assert episode.actions.shape == (len(episode), 4) and episode.actions.dtype == np.float32
    assert np.abs(episode.actions).max() <= 1.0
    # The state's first entries are the proprioception; the goal is observable (not zeros).
    assert episode.states.shape == (len(episode), 39)
    np.testing.assert_allclose(episode.states[:, :4], episode.proprio, rtol=1e-6)
    assert np.abs(episode.states[:, 36:39]).max() > 0
    assert episode.images[0].std() > 10 and episode.images[-1].std() > 10
    # The hand moves during the episode, and the images show it.
    assert np.linalg.norm(episode.proprio[-1, :3] - episode.proprio[0, :3]) > 0.02
    assert np.abs(episode.images[-1].astype(int) - episode.images[0]).mean() > 1


def test_rollout_stops_at_max_steps():
    env = make_env("drawer-open-v3", seed=0, image_size=32)
    try:
        episode = rollout_expert(env, seed=1, max_steps=20)
    finally:
        env.close()
        del env
        gc.collect()
    assert len(episode) == 20 and not episode.success and episode.success_step is None


def test_episode_checks_its_fields():
    images = np.zeros((3, 8, 8, 3), np.uint8)
    proprio, actions = np.zeros((3, 4), np.float32), np.zeros((2, 4), np.float32)
    with pytest.raises(ValueError, match="differ in length"):
        Episode(images, proprio, actions, success=False, success_step=None, seed=0)
    with pytest.raises(ValueError, match="success_step"):
        Episode(images, proprio, np.zeros((3, 4), np.float32), success=True, success_step=None, seed=0)


@pytest.mark.slow
def test_collect_demos_is_deterministic():
    first, failed = collect_demos("button-press-topdown-v3", n=2, image_size=32, camera="top_cap2", seed=3)
    again, failed_again = collect_demos("button-press-topdown-v3", n=2, image_size=32, camera="top_cap2", seed=3)
    other, _ = collect_demos("button-press-topdown-v3", n=1, image_size=32, camera="top_cap2", seed=4)
    assert len(first) == 2 and failed == failed_again == 0
    assert [e.seed for e in first] == [e.seed for e in again] == [episode_seed(3, 0), episode_seed(3, 1)]
    for a, b in zip(first, again):
        assert a.success and a.success_step == b.success_step
        np.testing.assert_array_equal(a.images, b.images)
        np.testing.assert_array_equal(a.proprio, b.proprio)
        np.testing.assert_array_equal(a.actions, b.actions)
    # Another episode (and another base seed) starts elsewhere: the button moved.
    assert not np.array_equal(first[0].actions[:5], first[1].actions[:5])
    assert not np.array_equal(first[0].actions[:5], other[0].actions[:5])
