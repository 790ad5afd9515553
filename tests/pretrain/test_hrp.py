"""HRP fine-tuning: the loss, which weights train, DDP equivalence, resuming after a kill."""

import os
import socket

import pytest
import torch
import torch.multiprocessing as mp

from hrp_pipeline.encoders.vit import VisionTransformer, layernorm_parameters
from hrp_pipeline.pretrain.hrp import AffordanceHeads, HRPModel, Lambdas, hrp_loss, select_trainable
from hrp_pipeline.pretrain.mae import MAE, patchify, random_masking
from hrp_pipeline.training import Distributed, LoopConfig, train_loop


def tiny_model(seed=0) -> HRPModel:
    torch.manual_seed(seed)
    encoder = VisionTransformer(embed_dim=32, depth=2, num_heads=2, patch_size=16, image_size=32)
    return HRPModel(encoder, AffordanceHeads(32, contact_modes=5, hidden=16))


def toy_batch(n: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Images whose labels are a function of them: the red and green levels give the position."""
    pos = torch.rand(n, 2, generator=generator) * 0.7 + 0.1
    image = 0.05 * torch.rand(n, 3, 32, 32, generator=generator)
    image[:, :2] += pos[:, :, None, None]
    image[:, 2] += 0.5
    return {
        "image": image,
        "contact": pos.repeat(1, 5), "contact_mask": (torch.rand(n, generator=generator) < 0.7).float(),
        "hand": pos, "hand_mask": torch.ones(n),
        "object": torch.cat([pos - 0.05, pos + 0.05], dim=1), "object_mask": torch.ones(n),
    }


def loss_fn(lambdas=Lambdas(1.0, 1.0, 1.0)):
    def loss(model, batch):
        return hrp_loss(model(batch["image"]), batch, lambdas)
    return loss


def test_loss_is_the_masked_weighted_sum_of_l2_norms():
    batch = toy_batch(4, torch.Generator().manual_seed(0))
    pred = {k: batch[k] + 0.1 * torch.arange(1, batch[k].shape[1] + 1) for k in ("contact", "hand", "object")}
    lambdas = Lambdas(ct=0.005, hand=0.5, obj=0.05)
    total, _ = hrp_loss(pred, batch, lambdas)
    # By hand: every row's error vector is 0.1 * (1, 2, ..., d), its norm 0.1 * sqrt(sum k^2).
    norm = lambda d: 0.1 * sum(k * k for k in range(1, d + 1)) ** 0.5  # noqa: E731
    expected = (0.005 * batch["contact_mask"] * norm(10) + 0.5 * norm(2) + 0.05 * norm(4)).mean()
    assert total.item() == pytest.approx(expected.item(), rel=1e-5)


def test_zero_mask_removes_the_terms_gradient_and_zero_lambda_equals_leaving_it_out():
    model = tiny_model()
    batch = toy_batch(6, torch.Generator().manual_seed(1))
    batch["contact_mask"] = torch.zeros(6)
    loss, _ = loss_fn()(model, batch)
    loss.backward()
    assert all(p.grad is None or torch.count_nonzero(p.grad) == 0 for p in model.heads.contact.parameters())
    assert any(torch.count_nonzero(p.grad) > 0 for p in model.heads.hand.parameters())

    batch = toy_batch(6, torch.Generator().manual_seed(2))
    with_zero, _ = hrp_loss(model(batch["image"]), batch, Lambdas(ct=0.0, hand=0.5, obj=0.05))
    without = {**batch, "contact_mask": torch.zeros(6)}
    left_out, _ = hrp_loss(model(batch["image"]), without, Lambdas(ct=123.0, hand=0.5, obj=0.05))
    assert with_zero.item() == left_out.item()


def test_layernorm_only_changes_only_layernorms():
    model = tiny_model()
    before = {k: v.clone() for k, v in model.encoder.state_dict().items()}
    trainable = select_trainable(model, "layernorm")
    assert len(trainable) == 2 * (2 * 2 + 1) == len(layernorm_parameters(model.encoder))
    optimizer = torch.optim.Adam([*trainable, *model.heads.parameters()], lr=1e-2)
    train_loop(model, optimizer, lambda step, g: toy_batch(8, g), loss_fn(), LoopConfig(steps=5, batch_size=8))
    norm_names = {n for n, m in model.encoder.named_modules() if isinstance(m, torch.nn.LayerNorm)}
    changed = 0
    for name, value in model.encoder.state_dict().items():
        if name.rsplit(".", 1)[0] in norm_names:
            changed += not torch.equal(value, before[name])
        else:
            assert torch.equal(value, before[name]), f"{name} changed under layernorm-only fine-tuning"
    assert changed == len(trainable)


def test_all_scheme_trains_everything():
    model = tiny_model()
    trainable = select_trainable(model, "all")
    assert len(trainable) == len(list(model.encoder.parameters()))
    with pytest.raises(ValueError, match="finetune_scheme"):
        select_trainable(model, "bias")


def test_loss_falls_on_learnable_labels():
    model = tiny_model()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    history = []
    train_loop(model, optimizer, lambda step, g: toy_batch(32, g), loss_fn(),
               LoopConfig(steps=150, batch_size=32, log_every=1), log=lambda step, v: history.append(v["loss"]))
    # Well below what the best constant prediction (the label means) scores: it learned the images.
    batch = toy_batch(512, torch.Generator().manual_seed(99))
    constant = {k: batch[k].mean(0, keepdim=True).expand_as(batch[k]) for k in ("contact", "hand", "object")}
    baseline = hrp_loss(constant, batch, Lambdas(1.0, 1.0, 1.0))[0].item()
    last = sum(history[-10:]) / 10
    assert last < 0.5 * baseline, (baseline, last)


def test_a_run_of_other_code_is_another_run(monkeypatch):
    """A checkpoint is resumed only by the code that wrote it: an edit to the training code (here
    its fingerprint) names another checkpoint, so a stale one is never finished from."""
    from hrp_pipeline.pretrain import run

    key = run.run_key("mae", {"steps": 10}, "inputs")
    assert run.run_key("mae", {"steps": 10}, "inputs") == key
    monkeypatch.setattr(run, "code_fingerprint", lambda module: "other code")
    assert run.run_key("mae", {"steps": 10}, "inputs") != key


def test_killed_run_resumes_to_the_same_result(tmp_path):
    def run(checkpoint, stop_at=None):
        model, logged = tiny_model(), []
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
        train_loop(model, optimizer, lambda step, g: toy_batch(8, g), loss_fn(),
                   LoopConfig(steps=10, batch_size=8, checkpoint_every=4, log_every=1), checkpoint=checkpoint,
                   stop_at=stop_at, log=lambda step, values: logged.append((step, values)))
        return model, logged

    straight, straight_log = run(tmp_path / "a.pt")
    _, killed_log = run(tmp_path / "b.pt", stop_at=7)  # killed at step 7: the last checkpoint is step 4
    assert torch.load(tmp_path / "b.pt", weights_only=True)["step"] == 4
    assert [step for step, _ in killed_log] == list(range(1, 8))
    resumed, resumed_log = run(tmp_path / "b.pt")
    for (name, a), b in zip(straight.state_dict().items(), resumed.state_dict().values()):
        assert torch.equal(a, b), name
    # The resumed run logs steps 1-4 again from the checkpoint, then 5-10: the whole curve, once.
    assert resumed_log == straight_log and [step for step, _ in straight_log] == list(range(1, 11))
    # A rerun that finds the finished run's checkpoint trains nothing and still logs the whole curve.
    again, again_log = run(tmp_path / "a.pt")
    assert again_log == straight_log
    # A finished checkpoint from before checkpoints kept the log: trained again, to the same
    # model and the whole curve (resumed, it would log nothing and leave dvclive no curve).
    state = torch.load(tmp_path / "a.pt", weights_only=True)
    del state["logged"]
    torch.save(state, tmp_path / "old.pt")
    old, old_log = run(tmp_path / "old.pt")
    assert old_log == straight_log
    for (name, a), b in zip(straight.state_dict().items(), old.state_dict().values()):
        assert torch.equal(a, b), name


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    dist = Distributed.from_env()
    model = tiny_model()
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    train_loop(model, optimizer, lambda step, g: toy_batch(8, g), loss_fn(), LoopConfig(steps=2, batch_size=8), dist=dist)
    if rank == 0:
        torch.save(model.state_dict(), out)
    torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_two_gloo_processes_equal_one_on_the_global_batch(tmp_path):
    torch.set_num_threads(1)
    single = tiny_model()
    optimizer = torch.optim.SGD(single.parameters(), lr=0.1)
    train_loop(single, optimizer, lambda step, g: toy_batch(8, g), loss_fn(), LoopConfig(steps=2, batch_size=8))
    mp.spawn(_ddp_worker, args=(2, _free_port(), str(tmp_path / "ddp.pt")), nprocs=2, join=True)
    ddp = torch.load(tmp_path / "ddp.pt", weights_only=True)
    for name, value in single.state_dict().items():
        torch.testing.assert_close(ddp[name], value, rtol=1e-5, atol=1e-6, msg=name)


def test_patchify_and_masking_by_hand():
    images = torch.arange(2 * 3 * 32 * 32, dtype=torch.float32).reshape(2, 3, 32, 32)
    patches = patchify(images, 16)
    assert patches.shape == (2, 4, 16 * 16 * 3)
    # Patch 1 is the top-right 16x16 block; its first entry is pixel (0, 16) of channel 0.
    assert patches[0, 1, 0] == images[0, 0, 0, 16] and patches[0, 1, 1] == images[0, 1, 0, 16]
    keep, mask = random_masking(196, 3, 0.75, torch.Generator().manual_seed(0))
    assert keep.shape == (3, 49) and mask.sum(dim=1).tolist() == [147.0] * 3
    assert (mask.gather(1, keep) == 0).all()


def test_mae_loss_falls():
    torch.manual_seed(0)
    encoder = VisionTransformer(embed_dim=32, depth=2, num_heads=2, patch_size=16, image_size=32)
    mae = MAE(encoder, decoder_dim=32, decoder_depth=1, decoder_heads=2)
    optimizer = torch.optim.AdamW(mae.parameters(), lr=3e-3)
    fixed = torch.rand(4, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    losses = []
    for step in range(40):
        keep, mask = random_masking(encoder.num_patches, 4, 0.5, torch.Generator().manual_seed(step))
        loss = mae(encoder.normalise(fixed), keep, mask, fixed)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert sum(losses[-5:]) / 5 < 0.7 * sum(losses[:5]) / 5


def test_label_batches_read_ahead_by_workers_are_the_in_process_batches(tmp_path):
    from hrp_pipeline.zarr_stores import LOSSLESS
    from hrp_pipeline.pretrain.dataset import AffordanceDataset
    from hrp_pipeline.pretrain.run import LabelBatches
    from hrp_pipeline.training import step_generator
    from tests.pretrain.test_dataset import write_clips_and_labels

    write_clips_and_labels(tmp_path, LOSSLESS)
    dataset = AffordanceDataset(tmp_path / "labels", tmp_path / "clips", image_size=32)
    here = LabelBatches(dataset, batch_size=5, augment=True)
    ahead = LabelBatches(dataset, batch_size=5, augment=True, workers=2, seed=7, steps=6)
    try:
        for step in (0, 1, 2, 4, 5):  # step 3 skipped: a run resumed from a checkpoint
            torch.testing.assert_close(ahead(step, step_generator(7, step)), here(step, step_generator(7, step)),
                                       rtol=0, atol=0)
    finally:
        ahead.prefetch.close()
