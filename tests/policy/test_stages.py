"""demos -> train-policy (2 seeds, and the reference policies) -> evaluate -> show-results through the CLI,
on one task, tiny everything."""

import json

import safetensors.torch

import pytest
import torch
from typer.testing import CliRunner

from hrp_pipeline.encoders.checkpoints import save_native
from hrp_pipeline.encoders.vit import VisionTransformer
from stages.cli import app

pytestmark = [pytest.mark.render, pytest.mark.slow]
TASK = "button-press-topdown-v3"


def test_robot_stages_end_to_end(write_params, tmp_path):
    runner = CliRunner()
    sim = {"tasks": [TASK], "camera": "top_cap2", "image_size": 48, "demos_per_task": 2, "eval_episodes": 1,
           "eval_batch": 2, "references": ["proprio", "random"], "seed": 0, "workers": 1}
    policy = {"encoder_mode": "frozen", "steps": 40, "batch_size": 16, "lr": 1e-3, "weight_decay": 1e-4,
              "hidden": [32, 32], "dropout": 0.2, "modes": 5, "augment": True, "bf16": False,
              "log_every": 10, "checkpoint_every": 1000}
    params = str(write_params(sim=sim, policy=policy, seeds=[0, 1]))
    for name in ("base", "hrp"):
        torch.manual_seed(len(name))
        save_native(VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32), tmp_path / name)
    result = runner.invoke(app, ["demos", "--params", params, "--out", str(tmp_path / "demos")])
    assert result.exit_code == 0, result.output
    for name in ("base", "hrp"):
        for seed in (0, 1):
            result = runner.invoke(app, ["train-policy", "--params", params, "--encoder", str(tmp_path / name),
                                         "--task", TASK, "--seed", str(seed), "--demos", str(tmp_path / "demos"),
                                         "--out", str(tmp_path / "policies" / name / TASK / f"seed-{seed}")])
            assert result.exit_code == 0, result.output
            assert f"seed {seed}: policy trained on" in result.output
        for seed in (0, 1):
            reference = {"base": "random", "hrp": "proprio"}[name]
            result = runner.invoke(app, ["train-policy", "--params", params, "--encoder", str(tmp_path / "base"),
                                         "--reference", reference, "--task", TASK, "--seed", str(seed), "--demos",
                                         str(tmp_path / "demos"), "--out",
                                         str(tmp_path / "policies" / reference / TASK / f"seed-{seed}")])
            assert result.exit_code == 0, result.output
    assert (tmp_path / "policies" / "random" / TASK / "seed-0" / "encoder" / "encoder.safetensors").exists()
    weights = [safetensors.torch.load_file(tmp_path / "policies" / "hrp" / TASK / f"seed-{s}" / "policy.safetensors")
               for s in (0, 1)]
    assert any(not torch.equal(weights[0][k], weights[1][k]) for k in weights[0]), "seeds must differ"
    out = tmp_path / "out"

    def evaluate(params_file: str):
        return runner.invoke(app, ["evaluate", "--params", params_file, "--encoder", f"base={tmp_path / 'base'}",
                                   "--encoder", f"hrp={tmp_path / 'hrp'}", "--policies", str(tmp_path / "policies"),
                                   "--metrics", str(out / "eval.json"), "--plot-rows", str(out / "rows.json"),
                                   "--paired", str(out / "paired.json"),
                                   "--chart", str(out / "eval.png"), "--gifs", str(out / "gifs")])

    result = evaluate(params)
    assert result.exit_code == 0, result.output
    assert "over 2 seed(s) x 1 episodes" in result.output
    table = json.loads((out / "eval.json").read_text())
    assert set(table) == {"base", "hrp", "proprio", "random"}
    paired = json.loads((out / "paired.json").read_text())["hrp-base"]
    assert paired["average"]["n"] == 2 and "p_value" in paired[TASK] and "Paired over (seed, start)" in result.output
    for row in table.values():
        assert set(row) == {TASK, "average"} and row[TASK]["n"] == 2  # 2 seeds x 1 episode, pooled
        assert 0 <= row[TASK]["mean"] <= 1 and row["average"]["n"] == 2
    rows = json.loads((out / "rows.json").read_text())
    assert len(rows) == 8 and {r["encoder"] for r in rows} == {"base", "hrp", "proprio", "random"}
    assert {r["policy_seed"] for r in rows} == {0, 1}
    starts = {(r["encoder"], r["policy_seed"]): r["start_seed"] for r in rows}
    assert starts["base", 0] == starts["hrp", 0] == starts["proprio", 0] == starts["random", 0] != starts["hrp", 1]
    # A seed without its trained policies: one clear error, no traceback.
    (tmp_path / "more").mkdir()
    missing = write_params(sim=sim, policy=policy, seeds=[0, 1, 2], folder=tmp_path / "more")
    result = evaluate(str(missing))
    assert result.exit_code == 1 and "no trained policy in" in result.output and "seed-2" in result.output
    assert (out / "eval.png").stat().st_size > 1000 and (out / "gifs" / f"{TASK}-hrp.gif").exists()
    result = runner.invoke(app, ["show-results", "--metrics", str(out / "eval.json"), "--paired", str(out / "paired.json")])
    assert result.exit_code == 0 and "button-press-topdown" in result.output and "hrp" in result.output
    assert "exact McNemar" in result.output and "proprio" in result.output
