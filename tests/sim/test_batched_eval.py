"""Batched evaluation gives the same episodes as one env at a time, and as any worker count.

A tiny policy acts on real rendered frames; the test compares every episode's actions step by
step (bit for bit) between batch sizes 1 and 3, and the stage's per-episode rows (a job per
seed, each with a rendering and a proprio-only policy) between 1 worker and 2 workers."""

import json
from dataclasses import asdict

import numpy as np
import pytest
import safetensors.torch
import torch

from hrp_pipeline.encoders.checkpoints import save_native
from hrp_pipeline.encoders.vit import VisionTransformer
from hrp_pipeline.policy.policy import BCPolicy
from hrp_pipeline.policy.train import POLICY_METADATA, POLICY_WEIGHTS, PolicyConfig
from hrp_pipeline.sim.config import SimConfig
from hrp_pipeline.sim.evaluate import close_envs, eval_starts, run_episodes
from hrp_pipeline.sim.metaworld_env import make_env

pytestmark = pytest.mark.render
TASK = "drawer-open-v3"


def tiny_policy(seed: int, proprio_only: bool = False) -> BCPolicy:
    torch.manual_seed(seed)
    encoder = None if proprio_only else VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32)
    policy = BCPolicy(0 if proprio_only else 32, 4, 4, hidden=(16, 16), encoder=encoder, embed_bf16=True)
    rng = np.random.default_rng(seed)
    policy.fit_normaliser(rng.normal(size=(16, 4)), rng.uniform(-1, 1, (16, 4)))
    return policy.eval()


class Recorder:
    """Delegates to a policy; keeps each episode's (first state, actions) (episodes by generator)."""

    def __init__(self, policy):
        self.policy, self.episodes = policy, {}

    def act_batch(self, observations, generators):
        actions = self.policy.act_batch(observations, generators)
        for obs, g, a in zip(observations, generators, actions):
            self.episodes.setdefault(id(g), (g, obs["state"].tobytes(), []))[2].append(a.tobytes())
        return actions

    def trajectories(self):
        return {first: actions for _, first, actions in self.episodes.values()}


def test_every_episode_acts_the_same_for_batch_1_and_batch_3():
    policy, starts = tiny_policy(0), eval_starts(0, 4)
    runs = {}
    for batch in (1, 3):
        envs = [make_env(TASK, seed=0, image_size=32) for _ in range(batch)]
        try:
            recorder = Recorder(policy)
            results = run_episodes(envs, recorder, starts, horizon=40, record_first=True)
        finally:
            close_envs(envs)
        runs[batch] = (recorder.trajectories(), results)
    (t1, r1), (t3, r3) = runs[1], runs[3]
    assert len(t1) == 4 and t1 == t3  # the same 40 actions, bit for bit, in every episode
    assert [(r.seed, r.success, r.steps) for r in r1] == [(r.seed, r.success, r.steps) for r in r3]
    assert [r.seed for r in r1] == starts
    assert all(np.array_equal(a, b) for a, b in zip(r1[0].frames, r3[0].frames, strict=True))
    assert len({a for actions in t1.values() for a in actions}) > 100  # the actions do vary


def save_policy(policy: BCPolicy, out, encoder_dir, reference=None) -> None:
    out.mkdir(parents=True)
    state = {k: v.contiguous() for k, v in policy.state_dict().items() if not k.startswith("encoder.")}
    safetensors.torch.save_file(state, out / POLICY_WEIGHTS)
    config = asdict(PolicyConfig(hidden=(16, 16)))
    (out / POLICY_METADATA).write_text(json.dumps({"config": config, "embed_dim": policy.embed_dim,
                                                   "proprio_dim": 4, "action_dim": 4, "reference": reference,
                                                   "encoder_dir": str(encoder_dir)}))


@pytest.mark.slow
def test_the_stage_rows_do_not_depend_on_workers_or_batch(tmp_path):
    from hrp_pipeline.rollouts import evaluate_rows, policy_dir

    seeds = (0, 1)
    for seed in seeds:
        policy = tiny_policy(seed)
        save_native(policy.encoder, tmp_path / "enc")
        save_policy(policy, policy_dir(tmp_path / "policies", "base", TASK, seed), tmp_path / "enc")
        save_policy(tiny_policy(seed, proprio_only=True), policy_dir(tmp_path / "policies", "proprio", TASK, seed),
                    tmp_path / "enc", reference="proprio")
    rows = {}
    for workers, batch in ((1, 1), (2, 3)):
        # One episode per seed keeps it short: the batch itself is covered above, here the pool.
        config = SimConfig(tasks=(TASK,), image_size=32, eval_episodes=1, eval_batch=batch, horizon=120, workers=workers)
        found = evaluate_rows(config, seeds, {"base": tmp_path / "enc", "proprio": None}, tmp_path / "policies")
        rows[workers] = [(r["encoder"], r["seed"], r["seeds"], r["successes"], r["steps"]) for r in found]
    assert rows[1] == rows[2] and len(rows[1]) == 4
    assert rows[1][0][2] == eval_starts(0, 1, 0) and rows[1][2][2] == eval_starts(0, 1, 1)
    # The rollout cache: a second run takes every rollout from it, with the same rows; a policy
    # whose weights changed is rolled out again (and only it).
    from hrp_pipeline.rollouts import EvalJob, RolloutCache

    config = SimConfig(tasks=(TASK,), image_size=32, eval_episodes=1, eval_batch=1, horizon=120, workers=1)
    encoders = {"base": tmp_path / "enc", "proprio": None}
    first = RolloutCache(tmp_path / "cache")
    fresh = evaluate_rows(config, seeds, encoders, tmp_path / "policies", cache=first)
    assert first.hits == 0 and len(list((tmp_path / "cache").rglob("*.json"))) == 4
    again = RolloutCache(tmp_path / "cache")
    assert evaluate_rows(config, seeds, encoders, tmp_path / "policies", cache=again) == fresh and again.hits == 4
    weights = policy_dir(tmp_path / "policies", "proprio", TASK, 1) / POLICY_WEIGHTS
    state = safetensors.torch.load_file(weights)
    safetensors.torch.save_file({k: v + 1 if v.is_floating_point() else v for k, v in state.items()}, weights)
    changed = RolloutCache(tmp_path / "cache")
    evaluate_rows(config, seeds, encoders, tmp_path / "policies", cache=changed)
    assert changed.hits == 3 and len(list((tmp_path / "cache").rglob("*.json"))) == 5
    # A damaged entry counts as none: rolled out again and replaced, not an error.
    job = EvalJob(TASK, 0, (("proprio", str(policy_dir(tmp_path / "policies", "proprio", TASK, 0)), ""),), "",
                  tuple(eval_starts(0, 1, 0)))
    (entry,) = [changed.path(key) for key in changed.keys(job, config).values()]
    entry.write_text('{"success": tr')
    damaged = RolloutCache(tmp_path / "cache")
    assert evaluate_rows(config, seeds, encoders, tmp_path / "policies", cache=damaged)[1] == fresh[1]
    assert damaged.hits == 3 and set(json.loads(entry.read_text())) == {"success", "steps"}
    # More episodes: the first start of each job comes from the cache (a seed's starts are a prefix
    # of its longer lists), only the second is rolled out, and the rows are those of a run without it.
    longer = SimConfig(tasks=(TASK,), image_size=32, eval_episodes=2, eval_batch=1, horizon=120, workers=1)
    extended = RolloutCache(tmp_path / "cache")
    rows = evaluate_rows(longer, seeds, encoders, tmp_path / "policies", cache=extended)
    assert extended.hits == 4 and len(list((tmp_path / "cache").rglob("*.json"))) == 9
    assert rows == evaluate_rows(longer, seeds, encoders, tmp_path / "policies")
    assert [r["seeds"] for r in rows] == [eval_starts(0, 2, 0)] * 2 + [eval_starts(0, 2, 1)] * 2
    # A recorded job (base at the first seed: its first episode's frames make the GIF) rolls out
    # that first start only; its second comes from the cache, and frames and rows are a cold run's.
    recorded = RolloutCache(tmp_path / "cache")
    warm = evaluate_rows(longer, seeds, encoders, tmp_path / "policies", record="base", cache=recorded)
    cold = evaluate_rows(longer, seeds, encoders, tmp_path / "policies", record="base")
    assert recorded.hits == 7 and len(warm[0]["frames"]) > 1 and [len(r["frames"]) for r in warm[1:]] == [0, 0, 0]
    assert all(np.array_equal(a, b) for a, b in zip(warm[0]["frames"], cold[0]["frames"], strict=True))
    assert [{**r, "frames": []} for r in warm] == [{**r, "frames": []} for r in cold] == rows


def test_image_jobs_count_as_the_long_ones():
    from hrp_pipeline.rollouts import EvalJob, _renders

    names = ("base", "proprio", "pose", "random")
    renders = {name: _renders(EvalJob(TASK, 0, ((name, "p", ""),), "", (0,))) for name in names}
    assert renders == {"base": True, "proprio": False, "pose": False, "random": True}
