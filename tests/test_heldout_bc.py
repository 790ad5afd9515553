"""scripts/heldout_bc.py: the BC head scored on held-out demos, folded by episode (the split that
matters), on hand-made inputs with a known answer, and the script end to end on real MuJoCo demos."""

import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from hrp_pipeline.policy.train import PolicyConfig

from .helpers import REPO


def _script():
    spec = importlib.util.spec_from_file_location("heldout_bc", REPO / "scripts" / "heldout_bc.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _episodes(n_episodes=12, per=20, seed=0):
    """Each episode's action is a fixed function of its goal (constant within the episode), as a
    reach towards a goal is; proprioception carries nothing about it."""
    rng = np.random.default_rng(seed)
    groups = np.repeat(np.arange(n_episodes), per)
    goal = rng.uniform(-1, 1, size=(n_episodes, 2))[groups]
    actions = np.concatenate([0.5 * goal, np.zeros((len(groups), 2))], axis=1).astype(np.float32)
    actions += 0.01 * rng.normal(size=actions.shape).astype(np.float32)
    proprio = rng.normal(size=(len(groups), 4)).astype(np.float32)
    return groups, goal.astype(np.float32), proprio, actions


@pytest.mark.slow
def test_an_input_that_codes_the_goal_generalises_and_an_episode_fingerprint_does_not():
    """A linear code of the goal predicts an unseen episode's action; features that only say which
    episode a frame is from fit the training episodes as well but know nothing about a held-out
    one, so by episode they score no better than no input at all. Split by frame, they would look
    as good as the goal itself."""
    heldout_scores = _script().heldout_scores
    groups, goal, proprio, actions = _episodes()
    config = PolicyConfig(steps=100, hidden=(32,), dropout=0.0, modes=1, lr=1e-2)
    code = goal @ np.random.default_rng(1).normal(size=(2, 6)).astype(np.float32)
    fingerprint = np.eye(12, dtype=np.float32)[groups]
    nothing = np.zeros((len(groups), 0), np.float32)
    scores = {name: heldout_scores(x, proprio, actions, groups, config, folds=4, seed=0)["action_mse"]
              for name, x in (("code", code), ("fingerprint", fingerprint), ("nothing", nothing))}
    by_frame = heldout_scores(fingerprint, proprio, actions, np.arange(len(groups)) % 4, config, folds=4,
                              seed=0)["action_mse"]
    assert scores["code"] < 0.25 * scores["nothing"], scores
    assert scores["fingerprint"] > 0.5 * scores["nothing"], scores
    assert by_frame < 0.25 * scores["fingerprint"], (by_frame, scores)


@pytest.mark.render
@pytest.mark.slow
def test_heldout_script_on_real_demos(write_params, tmp_path):
    """Every row (the encoder, the references) on real MuJoCo demos, with the correlation against
    per-rollout rows; an encoder named like a reference row is one error line."""
    from hrp_pipeline.encoders.checkpoints import save_native
    from hrp_pipeline.encoders.vit import VisionTransformer
    from hrp_pipeline.sim.config import SimConfig
    from hrp_pipeline.sim.demos import run_demos

    task = "button-press-topdown-v3"
    run_demos(SimConfig(tasks=(task,), image_size=32, demos_per_task=3, workers=1), tmp_path / "demos")
    torch.manual_seed(0)
    save_native(VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32), tmp_path / "tiny")
    params = write_params(sim={"tasks": [task]}, policy={"steps": 20, "hidden": [32]})
    rows = [{"encoder": e, "task": "button-press-topdown", "policy_seed": 0, "episode": i, "start_seed": i,
             "success": int(i < k), "steps": 10} for e, k in (("tiny", 1), ("proprio", 0), ("pose", 3), ("random", 2))
            for i in range(3)]
    (tmp_path / "episodes.json").write_text(json.dumps(rows))
    script = [sys.executable, str(REPO / "scripts" / "heldout_bc.py"), "--params", str(params),
              "--demos", str(tmp_path / "demos"), "--tasks", task, "--folds", "3", "--workers", "1"]
    done = subprocess.run([*script, "--encoder", f"tiny={tmp_path / 'tiny'}", "--episodes",
                           str(tmp_path / "episodes.json"), "--out", str(tmp_path / "heldout.json")],
                          capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    table = json.loads((tmp_path / "heldout.json").read_text())
    assert set(table["rows"]) == {"tiny", "proprio", "pose", "random"}
    for row in table["rows"].values():
        scores = row["button-press-topdown"]
        assert np.isfinite(scores["nll"]) and scores["action_mse"] >= 0
    assert table["vs_success"]["cells"] == 4 and -1 <= table["vs_success"]["spearman_mse_vs_success"] <= 1
    assert set(table["vs_success"]["within_task"]) == {"button-press-topdown"}
    again = subprocess.run([*script, "--table", str(tmp_path / "heldout.json"), "--episodes",
                            str(tmp_path / "episodes.json"), "--out", str(tmp_path / "again.json")],
                           capture_output=True, text=True, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert json.loads((tmp_path / "again.json").read_text()) == table  # the kept table, correlated again
    alone = subprocess.run([*script, "--table", str(tmp_path / "heldout.json"), "--out", str(tmp_path / "y.json")],
                           capture_output=True, text=True, cwd=tmp_path)
    assert alone.returncode != 0 and "give --episodes" in alone.stderr
    assert table["params"]["folds"] == 3 and table["params"]["policy"]["steps"] == 20
    refused = subprocess.run([*script, "--encoder", f"pose={tmp_path / 'tiny'}", "--out", str(tmp_path / "x.json")],
                             capture_output=True, text=True, cwd=tmp_path)
    assert refused.returncode != 0 and refused.stderr.strip().startswith("error:") and "pose" in refused.stderr
