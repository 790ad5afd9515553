"""demos -> train-policy (2 seeds, and the reference policies) -> evaluate -> show-results through the CLI,
on one task, tiny everything."""

import json
import shutil
import subprocess
import sys

import safetensors.torch

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from hrp_pipeline.checkpoint_files import CheckpointError
from hrp_pipeline.encoders.checkpoints import save_native
from hrp_pipeline.policy.train import load_policy
from hrp_pipeline.encoders.vit import VisionTransformer
from stages.cli import app
from tests.conftest import REPO

pytestmark = [pytest.mark.render, pytest.mark.slow]
TASK = "button-press-topdown-v3"


def test_robot_stages_end_to_end(write_params, tmp_path):
    runner = CliRunner()
    sim = {"tasks": [TASK], "camera": "top_cap2", "image_size": 48, "demos_per_task": 2, "eval_episodes": 1, "horizon": 50,
           "eval_batch": 2, "references": ["proprio", "random", "pose"], "seed": 0, "workers": 1}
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
                                         "--out", str(tmp_path / "policies" / name / f"seed-{seed}")])
            assert result.exit_code == 0, result.output
            assert f"seed {seed}: policy trained on" in result.output
        for seed in (0, 1):
            reference = {"base": "random", "hrp": "proprio"}[name]
            result = runner.invoke(app, ["train-policy", "--params", params, "--encoder", str(tmp_path / "base"),
                                         "--reference", reference, "--task", TASK, "--seed", str(seed), "--demos",
                                         str(tmp_path / "demos"), "--out",
                                         str(tmp_path / "policies" / reference / f"seed-{seed}")])
            assert result.exit_code == 0, result.output
    for seed in (0, 1):  # the privileged ceiling: the true object and goal pose, no image
        result = runner.invoke(app, ["train-policy", "--params", params, "--encoder", str(tmp_path / "base"),
                                     "--reference", "pose", "--task", TASK, "--seed", str(seed), "--demos",
                                     str(tmp_path / "demos"), "--out", str(tmp_path / "policies" / "pose" / f"seed-{seed}")])
        assert result.exit_code == 0 and "true object and goal pose" in result.output, result.output
    meta = json.loads((tmp_path / "policies" / "pose" / "seed-0" / TASK / "policy.json").read_text())
    assert meta["reference"] == "pose" and meta["embed_dim"] == 17
    assert (tmp_path / "policies" / "random" / "seed-0" / TASK / "encoder" / "encoder.safetensors").exists()
    weights = [safetensors.torch.load_file(tmp_path / "policies" / "hrp" / f"seed-{s}" / TASK / "policy.safetensors")
               for s in (0, 1)]
    assert any(not torch.equal(weights[0][k], weights[1][k]) for k in weights[0]), "seeds must differ"
    out = tmp_path / "out"

    def evaluate(params_file: str):
        return runner.invoke(app, ["evaluate", "--params", params_file, "--encoder", f"base={tmp_path / 'base'}",
                                   "--encoder", f"hrp={tmp_path / 'hrp'}", "--policies", str(tmp_path / "policies"),
                                   "--metrics", str(out / "eval.json"), "--plot-rows", str(out / "rows.json"),
                                   "--paired", str(out / "paired.json"),
                                   "--chart", str(out / "eval.png"), "--gifs", str(out / "gifs"),
                                   "--cache", str(tmp_path / "rollout-cache")])

    result = evaluate(params)
    assert result.exit_code == 0, result.output
    assert "over 2 seed(s) x 1 episodes" in result.output and "from the rollout cache" not in result.output
    table = json.loads((out / "eval.json").read_text())
    assert set(table) == {"base", "hrp", "proprio", "random", "pose"}
    paired = json.loads((out / "paired.json").read_text())["hrp-base"]
    assert paired["average"]["n"] == 2 and "p_value" in paired[TASK] and "Paired over (seed, start)" in result.output
    for row in table.values():
        assert set(row) == {TASK, "average"} and row[TASK]["n"] == 2  # 2 seeds x 1 episode, pooled
        assert 0 <= row[TASK]["mean"] <= 1 and row["average"]["n"] == 2
        floor, ceiling = table["proprio"][TASK]["mean"], table["pose"][TASK]["mean"]
        expected = (row[TASK]["mean"] - floor) / (ceiling - floor) if ceiling > floor else None
        assert row[TASK]["gap_closed"] == (expected if expected is None else pytest.approx(expected, abs=1e-4))
    rows = json.loads((out / "rows.json").read_text())
    assert len(rows) == 10 and {r["encoder"] for r in rows} == {"base", "hrp", "proprio", "random", "pose"}
    assert {r["policy_seed"] for r in rows} == {0, 1}
    starts = {(r["encoder"], r["policy_seed"]): r["start_seed"] for r in rows}
    assert starts["base", 0] == starts["hrp", 0] == starts["proprio", 0] == starts["random", 0] == starts["pose", 0]
    assert starts["hrp", 0] != starts["hrp", 1]
    # A seed without its trained policies: one clear error, no traceback.
    (tmp_path / "more").mkdir()
    missing = write_params(sim=sim, policy=policy, seeds=[0, 1, 2], folder=tmp_path / "more")
    result = evaluate(str(missing))
    assert result.exit_code == 1 and "no trained policy in" in result.output and "seed-2" in result.output
    # The encoders swapped (base's policies on HRP's encoder): refused, not measured silently wrong.
    swapped = runner.invoke(app, ["evaluate", "--params", params, "--encoder", f"base={tmp_path / 'hrp'}",
                                  "--encoder", f"hrp={tmp_path / 'base'}", "--policies", str(tmp_path / "policies"),
                                  "--metrics", str(tmp_path / "swapped" / "eval.json")])
    assert swapped.exit_code == 1 and "was trained on the encoder" in swapped.output, swapped.output
    assert f"--encoder base={tmp_path / 'base'}" in " ".join(swapped.output.split())
    assert not (tmp_path / "swapped").exists()
    # A damaged policy file is named as damaged, before any rollout.
    meta = tmp_path / "policies" / "base" / "seed-0" / TASK / "policy.json"
    kept = meta.read_bytes()
    meta.write_bytes(kept[: len(kept) // 2])
    damaged = evaluate(params)
    assert damaged.exit_code == 1 and "policy.json is damaged" in " ".join(damaged.output.split()), damaged.output
    meta.write_bytes(kept)
    # An encoder of another width than the policy was trained on (another pooling): named, not a torch error.
    wide = tmp_path / "base-grid2"
    shutil.copytree(tmp_path / "base", wide)
    spec = json.loads((wide / "encoder.json").read_text())
    (wide / "encoder.json").write_text(json.dumps({**spec, "pool": "grid2"}))
    with pytest.raises(CheckpointError, match=r"32-wide embedding, but its encoder .*base-grid2 gives 128"):
        load_policy(tmp_path / "policies" / "base" / "seed-0" / TASK, wide)
    assert (out / "eval.png").stat().st_size > 1000 and (out / "gifs" / f"{TASK}-hrp.gif").exists()
    result = runner.invoke(app, ["show-results", "--metrics", str(out / "eval.json"), "--paired", str(out / "paired.json"),
                                 "--probe", str(out / "none")])
    assert result.exit_code == 0 and "button-press-topdown" in result.output and "hrp" in result.output
    assert "exact McNemar" in result.output and "proprio" in result.output
    # Every number again from the per-rollout rows alone.
    again = runner.invoke(app, ["show-results", "--episodes", str(out / "rows.json"), "--probe", str(out / "none")])
    assert again.exit_code == 0 and again.output == result.output

    # evaluate killed mid-run leaves the complete metrics of the last run; run again, the same bytes.
    before = {name: (out / name).read_bytes() for name in ("eval.json", "paired.json", "rows.json")}
    args = ["evaluate", "--params", params, "--encoder", f"base={tmp_path / 'base'}", "--encoder",
            f"hrp={tmp_path / 'hrp'}", "--policies", str(tmp_path / "policies"), "--metrics", str(out / "eval.json"),
            "--plot-rows", str(out / "rows.json"), "--paired", str(out / "paired.json"), "--chart",
            str(out / "eval.png"), "--gifs", str(out / "gifs"), "--cache", str(tmp_path / "rollout-cache")]
    proc = subprocess.Popen([sys.executable, "-m", "stages.cli", *args], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    seen = b""
    while b"policy rollouts" not in seen and proc.poll() is None:
        seen += proc.stderr.read(1)
    proc.kill()
    proc.wait()
    assert {name: (out / name).read_bytes() for name in before} == before
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name]
    # Again: every job but the recorded one (HRP's first seed, whose frames make the GIF) from the
    # rollout cache, and the same bytes as rolled out.
    again = evaluate(params)
    assert again.exit_code == 0 and "9 rollout(s) from the rollout cache" in again.output, again.output
    assert {name: (out / name).read_bytes() for name in before} == before


def test_one_stage_trains_every_tasks_policy_the_same_in_any_number_of_workers(tmp_path):
    """train_policies: a policy folder per task, byte for byte the same in 1 or 2 worker processes
    (dvc.yaml's train_policy stage is one (encoder, seed), policy.workers tasks at a time)."""
    from hrp_pipeline.policy.train import PolicyConfig, train_policies
    from hrp_pipeline.precision import native_bf16
    from hrp_pipeline.sim.config import SimConfig
    from hrp_pipeline.sim.demos import run_demos

    tasks = (TASK, "drawer-open-v3")
    run_demos(SimConfig(tasks=tasks, image_size=32, demos_per_task=1, workers=1), tmp_path / "demos")
    torch.manual_seed(0)
    save_native(VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32), tmp_path / "base")
    outputs = {}
    for workers in (1, 2):
        config = PolicyConfig(steps=30, batch_size=8, hidden=(32, 32), bf16=False, log_every=10, workers=workers)
        metas = train_policies(config, tmp_path / "base", tmp_path / "demos", tasks, tmp_path / f"w{workers}",
                               seed=3, reference="random")  # embeds, and draws its own encoder
        assert [m["task"] for m in metas] == list(tasks) and {m["seed"] for m in metas} == {3}
        assert "workers" not in metas[0]["config"]  # how it ran is not part of the policy
        # embed_bf16 "auto" is recorded as what this CPU ran: evaluation embeds the same way.
        assert metas[0]["config"]["embed_bf16"] is native_bf16("cpu")
        outputs[workers] = {p.relative_to(tmp_path / f"w{workers}"): p.read_bytes()
                            for p in sorted((tmp_path / f"w{workers}").rglob("*")) if p.is_file()}
    assert {p.parts[0] for p in outputs[1]} == set(tasks)
    assert any(p.name == "policy.safetensors" for p in outputs[1]) and outputs[1] == outputs[2]
    weights = [outputs[1][p] for p in outputs[1] if p.name == "policy.safetensors"]
    assert weights[0] != weights[1], "each task trains its own policy"


def test_a_later_seed_reads_the_demo_embeddings_and_trains_the_same_policy(tmp_path):
    """The embedding cache (frozen mode): seed 4 after seed 3 finds every task's demo embeddings,
    and its policies are byte for byte those trained without any cache; a damaged entry, a changed
    encoder and the random-init reference all embed again."""
    from hrp_pipeline.policy.train import EmbeddingCache, PolicyConfig, train_policies
    from hrp_pipeline.sim.config import SimConfig
    from hrp_pipeline.sim.demos import run_demos

    tasks = (TASK, "drawer-open-v3")
    run_demos(SimConfig(tasks=tasks, image_size=32, demos_per_task=1, workers=1), tmp_path / "demos")
    torch.manual_seed(0)
    save_native(VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32), tmp_path / "base")
    config = PolicyConfig(steps=20, batch_size=8, hidden=(16, 16), bf16=False, log_every=10, workers=1)
    cache = tmp_path / "cache"

    def train(seed: int, out: str, use_cache: bool = True, encoder: str = "base", reference=None) -> tuple[dict, int]:
        kept = EmbeddingCache(cache) if use_cache else None
        train_policies(config, tmp_path / encoder, tmp_path / "demos", tasks, tmp_path / out, seed=seed,
                       reference=reference, cache=kept)
        files = {p.relative_to(tmp_path / out): p.read_bytes() for p in sorted((tmp_path / out).rglob("*")) if p.is_file()}
        return files, kept.hits if kept else 0

    assert train(3, "s3")[1] == 0  # the first seed embeds, and keeps the embeddings
    cached, hits = train(4, "s4")
    assert hits == len(tasks)
    assert cached == train(4, "s4-plain", use_cache=False)[0]
    entries = sorted(cache.rglob("*.safetensors"))
    assert len(entries) == len(tasks)
    entries[0].write_bytes(b"damaged")
    assert train(5, "s5")[1] == len(tasks) - 1  # the damaged one embedded again, and replaced
    assert train(6, "s6")[1] == len(tasks)
    torch.manual_seed(1)
    save_native(VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32), tmp_path / "other")
    assert train(3, "o3", encoder="other")[1] == 0  # another encoder's weights: another key
    assert train(3, "r3", reference="random")[1] == 0 and train(4, "r4", reference="random")[1] == 0


def test_frozen_copies_train_on_augmented_embeddings_cached_once(tmp_path):
    """policy.frozen_copies: every demo frame also embedded augmented (the same copies for every
    seed: cached once); a later seed reads them and trains byte for byte as without the cache;
    the copies are other embeddings than the plain frame's, and the policies they train differ;
    a policy without copies keeps the record it had (no frozen_copies key)."""
    from hrp_pipeline import zarr_stores
    from hrp_pipeline.policy.policy import BCPolicy
    from hrp_pipeline.policy.train import (EmbeddingCache, PolicyConfig, embed_augmented_copies, embed_demos,
                                           train_policies)
    from hrp_pipeline.sim.config import SimConfig
    from hrp_pipeline.sim.demos import run_demos

    run_demos(SimConfig(tasks=(TASK,), image_size=32, demos_per_task=1, workers=1), tmp_path / "demos")
    torch.manual_seed(0)
    encoder = VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32)
    save_native(encoder, tmp_path / "base")
    images = zarr_stores.open_demos(zarr_stores.demos_path(tmp_path / "demos", TASK))["images"][:8]
    policy = BCPolicy(32, 4, 4, encoder=encoder)
    copies = embed_augmented_copies(policy, images, 2)
    assert copies.shape == (2, 8, 32)
    torch.testing.assert_close(copies, embed_augmented_copies(policy, images, 2))  # a fixed seed
    plain = embed_demos(policy, images)
    assert not torch.allclose(copies[0], plain) and not torch.allclose(copies[0], copies[1])

    def train(seed: int, out: str, copies: int, cache: bool = True) -> tuple[dict, int]:
        config = PolicyConfig(steps=20, batch_size=8, hidden=(16, 16), bf16=False, log_every=10, workers=1,
                              frozen_copies=copies)
        kept = EmbeddingCache(tmp_path / "cache") if cache else None
        train_policies(config, tmp_path / "base", tmp_path / "demos", (TASK,), tmp_path / out, seed=seed, cache=kept)
        files = {p.relative_to(tmp_path / out): p.read_bytes() for p in sorted((tmp_path / out).rglob("*")) if p.is_file()}
        return files, kept.hits if kept else 0

    assert train(0, "c0", 2)[1] == 0
    found, hits = train(1, "c1", 2)
    assert hits == 2  # the plain embedding and the copies
    assert found == train(1, "c1-plain", 2, cache=False)[0]
    without = train(1, "n1", 0)[0]
    weights = [k for k in found if k.name == "policy.safetensors"][0]
    assert found[weights] != without[weights]
    meta = json.loads(without[weights.with_name("policy.json")])
    assert "frozen_copies" not in meta["config"] and json.loads(found[weights.with_name("policy.json")])[
        "config"]["frozen_copies"] == 2


@pytest.mark.parametrize("option, value", [("embed_dropout", 0.5), ("embed_components", 4)])
def test_image_head_options_train_other_policies_and_are_recorded_only_when_used(tmp_path, option, value):
    """policy.embed_dropout and policy.embed_components: the stage's image policies train with them
    (other weights than without) and record them, a policy without them keeps the record it had (no
    key), and the pose ceiling and the no-image floor do not use them (their numbers are not an
    image embedding: the same weights and record). The loaded policy acts through what it trained
    with (embed_components: the projection, fitted on its own demo embeddings)."""
    from hrp_pipeline import zarr_stores
    from hrp_pipeline.policy.train import PolicyConfig, embed_demos, train_policies
    from hrp_pipeline.sim.config import SimConfig
    from hrp_pipeline.sim.demos import run_demos

    run_demos(SimConfig(tasks=(TASK,), image_size=32, demos_per_task=2, workers=1), tmp_path / "demos")
    torch.manual_seed(0)
    save_native(VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32), tmp_path / "base")

    def train(out: str, options: dict, reference: str | None = None) -> tuple[bytes, dict]:
        config = PolicyConfig(steps=20, batch_size=8, hidden=(16, 16), bf16=False, embed_bf16=False, log_every=10,
                              workers=1, **options)
        train_policies(config, tmp_path / "base", tmp_path / "demos", (TASK,), tmp_path / out, seed=0,
                       reference=reference)
        folder = tmp_path / out / TASK
        return (folder / "policy.safetensors").read_bytes(), json.loads((folder / "policy.json").read_text())

    plain, plain_meta = train("plain", {})
    changed, changed_meta = train("changed", {option: value})
    assert plain != changed
    assert option not in plain_meta["config"] and changed_meta["config"][option] == value
    for reference in ("pose", "proprio"):
        assert train(f"{reference}-plain", {}, reference) == train(f"{reference}-changed", {option: value}, reference)

    policy = load_policy(tmp_path / "changed" / TASK)
    demos = zarr_stores.open_demos(zarr_stores.demos_path(tmp_path / "demos", TASK))
    images, proprio = demos["images"][:], demos["proprio"][:]
    if option == "embed_components":
        assert policy.embed_components == value and bool(policy.projection_fitted)
        embedding = embed_demos(policy, images)
        torch.testing.assert_close(policy.embed_mean, embedding.mean(0), atol=1e-4, rtol=1e-4)  # its own frames
    action = policy.act({"image": images[5], "proprio": proprio[5]}, torch.Generator().manual_seed(0),
                        mode="most_likely")
    assert action.shape == (4,) and np.isfinite(action).all()
