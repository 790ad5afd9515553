"""The probe: cross-validated by episode (the split that matters), on hand-made features with a
known answer, and the stage end to end on real MuJoCo demos."""

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from hrp_pipeline.probe import ProbeConfig, _ridge_predictions, cross_validated_r2
from hrp_pipeline.zarr_stores import episode_of_rows


def _episodes(n_episodes=8, per=30, seed=0):
    rng = np.random.default_rng(seed)
    groups = np.repeat(np.arange(n_episodes), per)
    goal = rng.normal(size=(n_episodes, 3))[groups]  # constant within an episode, as a goal is
    hand = rng.normal(size=(len(groups), 3))
    obj = rng.normal(size=(len(groups), 3))
    return groups, {"object": obj, "goal": goal, "hand": hand}, rng


@pytest.mark.parametrize("n_rows", [30, 200])  # fewer rows than columns (the probe's case) and more
def test_the_ridge_fits_are_sklearns(n_rows):
    """One eigendecomposition for every penalty predicts what a Ridge fit per penalty predicts."""
    from sklearn.linear_model import Ridge

    rng = np.random.default_rng(1)
    x = rng.normal(size=(n_rows + 20, 60)) * rng.uniform(0.1, 10, 60) + rng.normal(size=60)
    x[:, 7] = 3.0  # a constant column, left as it is by the standardisation
    y = x[:, :9] @ rng.normal(size=(9, 9)) + rng.normal(size=(n_rows + 20, 9)) + 5
    train, test = slice(0, n_rows), slice(n_rows, None)
    alphas = (0.1, 10.0, 1000.0)
    mean, std = x[train].mean(0), x[train].std(0)
    std = np.where(std < 1e-8, 1.0, std)
    a, b = (x[train] - mean) / std, (x[test] - mean) / std
    for alpha, predicted in zip(alphas, _ridge_predictions(x[train], y[train], x[test], alphas)):
        np.testing.assert_allclose(predicted, Ridge(alpha=alpha).fit(a, y[train]).predict(b), rtol=1e-7, atol=1e-7)


def test_a_linear_code_of_the_positions_scores_near_one_and_noise_near_zero():
    groups, targets, rng = _episodes()
    mix = rng.normal(size=(9, 40))
    y = np.concatenate([targets[t] for t in ("object", "goal", "hand")], axis=1)
    scores = cross_validated_r2(y @ mix + 0.01 * rng.normal(size=(len(y), 40)), targets, groups)
    assert all(v > 0.99 for v in scores.values()), scores
    scores = cross_validated_r2(rng.normal(size=(len(y), 40)), targets, groups)
    assert all(v < 0.05 for v in scores.values()), scores


def test_folds_by_episode_so_an_episode_fingerprint_does_not_count_as_knowing_the_goal():
    """Features that only say which episode a frame is from would predict a per-episode goal
    perfectly under a split by frame; by episode, they know nothing about an unseen episode."""
    groups, targets, _ = _episodes()
    fingerprint = np.eye(8)[groups]
    by_episode = cross_validated_r2(fingerprint, targets, groups)
    by_frame = cross_validated_r2(fingerprint, targets, np.arange(len(groups)) % 5)  # frames shuffled into folds
    assert by_frame["goal"] > 0.95 and by_episode["goal"] < 0.05


def test_a_constant_target_has_no_score_and_few_episodes_are_refused():
    groups, targets, rng = _episodes()
    targets["goal"] = np.zeros_like(targets["goal"])
    assert cross_validated_r2(rng.normal(size=(len(groups), 5)), targets, groups)["goal"] is None
    with pytest.raises(ValueError, match="at least 3 episodes"):
        cross_validated_r2(rng.normal(size=(20, 5)), {k: v[:20] for k, v in targets.items()}, np.repeat([0, 1], 10))
    assert list(episode_of_rows(np.array([2, 5]))) == [0, 0, 1, 1, 1]
    with pytest.raises(ValueError, match="folds"):
        ProbeConfig(folds=1)


@pytest.mark.render
@pytest.mark.slow
def test_probe_stage_on_real_demos(write_params, tmp_path):
    from hrp_pipeline.encoders.checkpoints import save_native
    from hrp_pipeline.encoders.vit import VisionTransformer
    from hrp_pipeline.sim.config import SimConfig
    from hrp_pipeline.sim.demos import run_demos
    from stages.cli import app

    task = "button-press-topdown-v3"
    run_demos(SimConfig(tasks=(task,), image_size=32, demos_per_task=3, workers=1), tmp_path / "demos")
    for name in ("base", "hrp"):
        torch.manual_seed(len(name))
        save_native(VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32), tmp_path / name)
    params = write_params(sim={"tasks": [task]}, probe={"folds": 3, "frame_stride": 4})
    result = CliRunner().invoke(app, ["probe", "--params", str(params), "--encoder", f"base={tmp_path / 'base'}",
                                      "--encoder", f"hrp={tmp_path / 'hrp'}", "--demos", str(tmp_path / "demos"),
                                      "--metrics", str(tmp_path / "probe.json")])
    assert result.exit_code == 0, result.output
    assert "probe: embedding in float32" in result.output or "probe: embedding in bfloat16" in result.output
    table = json.loads((tmp_path / "probe.json").read_text())
    assert set(table) == {"base", "hrp", "random"}
    for row in table.values():
        assert set(row) == {task, "average"}
        assert set(row[task]) == {"object", "goal", "hand"}
        # The hand moves in every demo: a score exists, at most 1 (held-out episodes can score below 0).
        assert row[task]["hand"] is not None and row[task]["hand"] <= 1
    assert "probe R^2" in result.output and "hand" in result.output


@pytest.mark.render
@pytest.mark.slow
def test_probe_on_many_starts_script(write_params, tmp_path):
    """scripts/probe_starts.py: the probe's fit on start frames of many starts, for each number of
    starts, for the given encoders and the random-init control; too few starts are refused."""
    import subprocess
    import sys

    import yaml

    from hrp_pipeline.encoders.checkpoints import save_native
    from hrp_pipeline.encoders.vit import VisionTransformer

    from .helpers import REPO

    task = "button-press-topdown-v3"  # the button (object and goal) moves from start to start
    torch.manual_seed(0)
    save_native(VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32), tmp_path / "tiny")
    sim = {**yaml.safe_load((REPO / "params.yaml").read_text())["sim"], "tasks": [task], "image_size": 32}
    params = write_params(sim=sim, probe={"folds": 3, "alphas": [1.0, 100.0]})
    script = [sys.executable, str(REPO / "scripts" / "probe_starts.py"), "--params", str(params),
              "--encoder", f"tiny={tmp_path / 'tiny'}", "--out", str(tmp_path / "starts.json")]
    done = subprocess.run([*script, "--starts", "6,12"], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    table = json.loads((tmp_path / "starts.json").read_text())
    assert set(table["by_starts"]) == {"6", "12"} and table["tasks"] == [task]
    for rows in table["by_starts"].values():
        assert set(rows) == {"tiny", "random"}
        scores = rows["tiny"][task]
        assert scores["goal"] is not None and scores["goal"] <= 1
    assert "start frames of 12 starts per task" in done.stdout
    refused = subprocess.run([*script, "--starts", "2"], capture_output=True, text=True, cwd=tmp_path)
    assert refused.returncode != 0 and "at least 3 starts" in refused.stderr
