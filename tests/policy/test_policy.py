"""BC policy: learning with the project's train loop, frozen vs fine-tuned encoder, the saved
normaliser, acting on one observation; and the crop + blur augmentation it trains with."""

import math

import numpy as np
import pytest
import torch

from hrp_pipeline.encoders.vit import VisionTransformer
from hrp_pipeline.policy.augment import (
    AugmentConfig,
    augment,
    blur_kernel_size,
    gaussian_blur,
    random_crop_boxes,
    resized_crop,
)
from hrp_pipeline.policy.policy import EMBED_CHUNK, BCPolicy, augment_seeds, bc_loss
from hrp_pipeline.training import LoopConfig, train_loop

D, P, A = 16, 4, 4


# -- an easily learnable task: the action is a smooth function of the embedding and proprio ----
def target_action(embedding: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
    g = torch.Generator().manual_seed(123)
    m = torch.randn(D, A, generator=g) / math.sqrt(D)
    n = torch.randn(P, A, generator=g)
    return 0.8 * torch.tanh(embedding @ m + proprio @ n)


def toy_data(n: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    embedding = torch.randn(n, D, generator=g)
    proprio = torch.rand(n, P, generator=g) * torch.tensor([0.6, 0.4, 0.3, 1.0]) + torch.tensor([0.0, 0.5, 0.1, -0.5])
    return {"embedding": embedding, "proprio": proprio, "action": target_action(embedding, proprio)}


def tiny_encoder(seed: int = 0) -> VisionTransformer:
    torch.manual_seed(seed)
    return VisionTransformer(embed_dim=32, depth=1, num_heads=2, patch_size=8, image_size=16)


def image_data(n: int, seed: int, side: int = 16) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "image": torch.randint(0, 256, (n, 3, side, side), generator=g, dtype=torch.uint8),
        "proprio": torch.rand(n, P, generator=g),
        "action": torch.rand(n, A, generator=g) * 2 - 1,
    }


def sampler(data: dict[str, torch.Tensor], batch_size: int, aug_seed: bool = False):
    n = len(data["action"])

    def make_batch(step: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        rows = torch.randint(0, n, (batch_size,), generator=generator)
        batch = {k: v[rows] for k, v in data.items()}
        if aug_seed:
            batch["aug_seed"] = augment_seeds(batch_size, generator)
        return batch

    return make_batch


def mean_nll(policy: BCPolicy, data: dict[str, torch.Tensor]) -> float:
    policy.eval()
    with torch.no_grad():
        return policy.loss(data)[0].item()


# -- learning -------------------------------------------------------------------------------------
@pytest.fixture
def one_thread():
    # Small matrices on a shared 2-core machine: extra intra-op threads only contend (5x slower).
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_default_architecture_is_the_papers():
    policy = BCPolicy(768)
    assert policy.input_norm.num_features == 768 + 4
    layers = [type(m).__name__ for m in policy.mlp]
    assert layers == ["Linear", "ReLU", "Dropout"] * 2
    assert [policy.mlp[i].out_features for i in (0, 3)] == [512, 512]
    assert all(policy.mlp[i].p == 0.2 for i in (2, 5))
    assert (policy.head.modes, policy.head.action_dim, policy.head.min_std, policy.head.tanh_means) == (5, 4, 1e-4, True)
    assert policy.encoder_mode == "frozen" and policy.encoder is None


def test_policy_learns_a_simple_function_with_the_train_loop(one_thread):
    torch.manual_seed(0)
    train, held_out = toy_data(4096, seed=1), toy_data(256, seed=2)
    policy = BCPolicy(D, proprio_dim=P, action_dim=A, hidden=(256, 256))  # dropout 0.2, 5 modes as the paper
    policy.fit_normaliser(train["proprio"].numpy(), train["action"].numpy())
    before = mean_nll(policy, held_out)
    optimizer = torch.optim.Adam(policy.trainable_parameters(), lr=1e-3, weight_decay=1e-4)
    logged = []
    train_loop(policy, optimizer, sampler(train, 128), bc_loss, LoopConfig(steps=400, batch_size=128, log_every=100),
               log=lambda step, terms: logged.append(terms))
    after = mean_nll(policy, held_out)
    assert set(logged[-1]) == {"loss", "nll"}
    assert after < min(before - 6.0, -3.0), (before, after)  # 4 dims in [-1, 1]: from about +4.5 to about -7.5

    errors = {}
    for mode in ("sample", "most_likely"):
        actions = np.stack([
            policy.act({"embedding": e.numpy(), "proprio": p.numpy()}, generator=torch.Generator().manual_seed(i), mode=mode)
            for i, (e, p) in enumerate(zip(held_out["embedding"], held_out["proprio"]))
        ])
        errors[mode] = float(np.abs(actions - held_out["action"].numpy()).mean())
    spread = float(held_out["action"].std())
    assert errors["most_likely"] < 0.1 * spread, (errors, spread)
    assert errors["sample"] < 0.2 * spread, (errors, spread)


# -- encoder modes --------------------------------------------------------------------------------
def test_frozen_mode_never_updates_the_encoder():
    encoder = tiny_encoder()
    policy = BCPolicy(32, encoder=encoder, finetune_encoder=False, hidden=(32, 32))
    data = image_data(64, seed=0)
    policy.fit_normaliser(data["proprio"], data["action"])
    encoder_before = {k: v.clone() for k, v in encoder.state_dict().items()}
    head_before = policy.head.mean.weight.detach().clone()
    assert not any(p.requires_grad for p in encoder.parameters())
    assert {id(p) for p in policy.trainable_parameters()}.isdisjoint({id(p) for p in encoder.parameters()})
    # Even an optimiser over *all* parameters, with weight decay, must leave the encoder alone.
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-2, weight_decay=1e-4)
    train_loop(policy, optimizer, sampler(data, 16, aug_seed=True), bc_loss, LoopConfig(steps=5, batch_size=16))
    assert policy.training and not encoder.training  # a frozen encoder stays in eval mode
    for key, value in encoder.state_dict().items():
        assert torch.equal(value, encoder_before[key]), key
    assert not torch.equal(policy.head.mean.weight, head_before)


def test_finetune_mode_trains_the_encoder_end_to_end():
    encoder = tiny_encoder()
    policy = BCPolicy(32, encoder=encoder, finetune_encoder=True, hidden=(32, 32))
    data = image_data(64, seed=0, side=24)  # resized to the encoder's 16
    policy.fit_normaliser(data["proprio"], data["action"])
    before = {k: v.clone() for k, v in encoder.state_dict().items()}
    optimizer = torch.optim.Adam(policy.trainable_parameters(), lr=1e-3)
    assert len(optimizer.param_groups[0]["params"]) == len(list(policy.parameters()))
    train_loop(policy, optimizer, sampler(data, 16, aug_seed=True), bc_loss, LoopConfig(steps=3, batch_size=16))
    changed = [k for k, v in encoder.state_dict().items() if not torch.equal(v, before[k])]
    assert set(changed) == set(before)  # every encoder tensor moved
    with pytest.raises(KeyError, match="image"):
        policy.loss({"embedding": torch.zeros(2, 32), "proprio": torch.zeros(2, P), "action": torch.zeros(2, A)})
    with pytest.raises(ValueError, match="needs an encoder"):
        BCPolicy(32, finetune_encoder=True)


def test_augmentation_is_seeded_from_the_batch_and_only_in_training():
    data = image_data(8, seed=3)

    def loss(augment_cfg, seed, train=True):
        # The same weights every call (tiny_encoder seeds torch), no dropout: only the crops differ.
        policy = BCPolicy(32, encoder=tiny_encoder(), finetune_encoder=True, hidden=(16,), dropout=0.0, augment=augment_cfg)
        policy.fit_normaliser(data["proprio"], data["action"])
        policy.train(train)
        batch = {**data, "aug_seed": torch.full((8,), seed, dtype=torch.int64)}
        return policy.loss(batch)[0].item()

    assert loss(True, 1) == loss(True, 1)
    assert loss(True, 1) != loss(True, 2)
    assert loss(False, 1) == loss(False, 2)
    assert loss(True, 1, train=False) == loss(True, 2, train=False) == loss(False, 1, train=False)


def test_uint8_and_float_images_give_the_same_action():
    policy = BCPolicy(32, encoder=tiny_encoder(), finetune_encoder=True, hidden=(16,))
    data = image_data(8, seed=4)
    policy.fit_normaliser(data["proprio"], data["action"])
    image = data["image"][0].permute(1, 2, 0).numpy()
    obs = {"proprio": data["proprio"][0].numpy()}
    a = policy.act({**obs, "image": image}, generator=torch.Generator().manual_seed(0))
    b = policy.act({**obs, "image": image.astype(np.float32) / 255}, generator=torch.Generator().manual_seed(0))
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_a_rows_embedding_and_action_do_not_depend_on_the_other_rows(one_thread):
    # Frames come channels-last from the env (an (S, S, 3) stack permuted): a full chunk of
    # EMBED_CHUNK distinct frames and a padded chunk must reach the encoder in one memory layout,
    # or the patch convolution rounds a row differently (found on the AMD EPYC: 5e-7 at the
    # embedding, a GIF that differed when its episode ran beside 7 others).
    torch.manual_seed(0)
    encoder = VisionTransformer(embed_dim=192, depth=1, num_heads=3, patch_size=16, image_size=112)
    policy = BCPolicy(encoder.embed_dim, P, A, hidden=(16,), encoder=encoder)
    rng = np.random.default_rng(0)
    policy.fit_normaliser(rng.normal(size=(16, P)), rng.uniform(-1, 1, (16, A)))
    frames = rng.integers(0, 256, (EMBED_CHUNK, 128, 128, 3), dtype=np.uint8)
    x = torch.from_numpy(frames).permute(0, 3, 1, 2)
    full = policy.embed_frozen(x)
    for n in (1, 3):
        assert torch.equal(policy.embed_frozen(x[:n]), full[:n])
    obs = [{"image": f, "proprio": np.zeros(P, np.float32)} for f in frames]
    together = policy.act_batch(obs, [torch.Generator().manual_seed(i) for i in range(EMBED_CHUNK)])
    alone = policy.act_batch(obs[:1], [torch.Generator().manual_seed(0)])
    assert np.array_equal(together[:1], alone)


# -- normaliser and acting ------------------------------------------------------------------------
def test_normaliser_maps_actions_to_unit_range_and_back():
    policy = BCPolicy(D, hidden=(8,))
    actions = torch.tensor([[0.0, -2.0, 5.0, 0.3], [1.0, 2.0, 7.0, 0.3], [0.5, 0.0, 6.5, 0.3]])
    proprio = torch.tensor([[1.0, 2.0, 3.0, 4.0], [3.0, 2.0, 5.0, 0.0], [2.0, 2.0, 4.0, 2.0]])
    policy.fit_normaliser(proprio, actions)
    normalised = policy.normalise_action(actions)
    expected = torch.tensor([[-1.0, -1.0, -1.0, 0.0], [1.0, 1.0, 1.0, 0.0], [0.0, 0.0, 0.5, 0.0]])
    torch.testing.assert_close(normalised, expected)  # min -> -1, max -> 1, a constant column -> 0
    torch.testing.assert_close(policy.unnormalise_action(normalised), actions)
    norm_p = policy.normalise_proprio(proprio)
    torch.testing.assert_close(norm_p.mean(0), torch.zeros(P), atol=1e-6, rtol=0)
    torch.testing.assert_close(norm_p[:, 1], torch.zeros(3))  # constant proprio column: std 1, centred


def test_embed_dropout_drops_embedding_columns_only_and_only_in_training():
    batch = toy_data(256, seed=3)
    policy = BCPolicy(D, hidden=(8,), dropout=0.0, embed_dropout=0.5)
    policy.fit_normaliser(batch["proprio"], batch["action"])
    policy.mlp = torch.nn.Identity()  # look at what the MLP is given
    policy.train()
    seen = policy.features(batch)
    norm = torch.nn.BatchNorm1d(D + P)  # the input normalisation, in training mode: batch statistics
    inputs = torch.cat([batch["embedding"], policy.normalise_proprio(batch["proprio"])], dim=1)
    expected = norm(inputs).detach()
    torch.testing.assert_close(seen[:, D:], expected[:, D:])  # proprio: never dropped
    kept = seen[:, :D] != 0
    assert 0.4 < kept.float().mean() < 0.6
    torch.testing.assert_close(seen[:, :D][kept], 2 * expected[:, :D][kept])  # inverted dropout: kept x 1/(1-p)
    policy.eval()
    torch.testing.assert_close(policy.features(batch), norm.eval()(inputs).detach())
    # At 0 (the default) the head draws no random numbers for it: the same training as before.
    plain = BCPolicy(D, hidden=(8,), dropout=0.0)
    plain.fit_normaliser(batch["proprio"], batch["action"])
    state = torch.get_rng_state()
    plain.features(batch)
    assert torch.equal(state, torch.get_rng_state())
    with pytest.raises(ValueError, match="embed_dropout"):
        BCPolicy(0, proprio_dim=P, embed_dropout=0.5)  # no embedding to drop
    with pytest.raises(ValueError, match="embed_dropout"):
        BCPolicy(D, embed_dropout=1.0)


def test_embed_components_read_the_embedding_through_its_principal_components():
    """policy.embed_components: the head reads the standardised embedding through the first k right
    singular vectors of the standardised training embeddings (fixed signs), not the embedding;
    proprio stays as it is."""
    k = 3
    batch = toy_data(256, seed=4)
    # Embeddings with k strong directions and weak noise: the fit must find those k directions.
    g = torch.Generator().manual_seed(5)
    directions = torch.linalg.qr(torch.randn(D, k, generator=g)).Q  # (D, k), orthonormal
    scale = torch.linspace(0.5, 2.0, D)  # columns of unequal spread: standardised before the fit
    batch["embedding"] = (torch.randn(256, k, generator=g) * torch.tensor([5.0, 3.0, 2.0]) @ directions.T
                          + 0.01 * torch.randn(256, D, generator=g)) * scale + 7.0
    policy = BCPolicy(D, hidden=(8,), dropout=0.0, embed_components=k)
    policy.fit_normaliser(batch["proprio"], batch["action"])
    with pytest.raises(RuntimeError, match="projection is not fitted"):
        policy.features(batch)
    policy.fit_projection(batch["embedding"])
    basis = policy.embed_basis
    torch.testing.assert_close(basis.T @ basis, torch.eye(k), atol=1e-5, rtol=0)
    # Spans the planted directions, strongest first.
    standardised = (batch["embedding"] - batch["embedding"].mean(0)) / batch["embedding"].std(0, unbiased=False)
    torch.testing.assert_close(policy.embed_std, batch["embedding"].std(0, unbiased=False), atol=1e-4, rtol=1e-4)
    residual = standardised - standardised @ basis @ basis.T  # what the k components leave: the noise only
    assert float(residual.pow(2).sum() / standardised.pow(2).sum()) < 1e-3
    spread = (standardised @ basis).var(0)
    assert bool((spread[:-1] > spread[1:]).all())
    assert bool((basis.gather(0, basis.abs().argmax(0, keepdim=True)) > 0).all())  # the sign rule
    torch.testing.assert_close(policy.embed_mean, batch["embedding"].mean(0), atol=1e-5, rtol=1e-5)
    policy.mlp = torch.nn.Identity()
    policy.eval()
    projected = standardised @ basis
    inputs = torch.cat([projected, policy.normalise_proprio(batch["proprio"])], dim=1)
    torch.testing.assert_close(policy.features(batch), policy.input_norm(inputs), atol=1e-5, rtol=1e-5)
    # Saved and loaded with the weights.
    again = BCPolicy(D, hidden=(8,), dropout=0.0, embed_components=k)
    again.load_state_dict(policy.state_dict(), strict=False)
    torch.testing.assert_close(again.embed_basis, basis)
    # 0 (the default): no projection, no buffers, the paper's head.
    assert "embed_basis" not in BCPolicy(D).state_dict()
    BCPolicy(D).fit_projection(batch["embedding"])  # a no-op
    with pytest.raises(ValueError, match="embed_components"):
        BCPolicy(D, embed_components=D + 1)
    with pytest.raises(ValueError, match="embed_components"):
        BCPolicy(0, proprio_dim=P, embed_components=2)
    encoder = tiny_encoder()
    with pytest.raises(ValueError, match="embed_components"):
        BCPolicy(encoder.out_dim, encoder=encoder, finetune_encoder=True, embed_components=2)
    with pytest.raises(ValueError, match="at least 2"):
        BCPolicy(D, embed_components=k).fit_projection(batch["embedding"][:1])
    from hrp_pipeline.config import ConfigError
    from hrp_pipeline.policy.train import PolicyConfig

    with pytest.raises(ConfigError, match="set policy.embed_components=0"):  # one line, before any work
        PolicyConfig(encoder_mode="finetune", embed_components=16)
    PolicyConfig(encoder_mode="finetune")  # without it: the paper's head


def test_loss_and_act_refuse_an_unfitted_normaliser():
    policy = BCPolicy(D, hidden=(8,))
    batch = toy_data(4, seed=0)
    with pytest.raises(RuntimeError, match="fit_normaliser"):
        policy.loss(batch)
    with pytest.raises(RuntimeError, match="fit_normaliser"):
        policy.act({"embedding": np.zeros(D), "proprio": np.zeros(P)})


def test_state_dict_round_trip_keeps_the_normaliser(tmp_path):
    data = image_data(32, seed=5)
    data["action"] = data["action"] * 3  # a range wider than the env's, so un-normalising matters
    policy = BCPolicy(32, encoder=tiny_encoder(0), finetune_encoder=True, hidden=(16, 16))
    policy.fit_normaliser(data["proprio"], data["action"])
    optimizer = torch.optim.Adam(policy.trainable_parameters(), lr=1e-3)
    train_loop(policy, optimizer, sampler(data, 8), bc_loss, LoopConfig(steps=3, batch_size=8))
    torch.save(policy.state_dict(), tmp_path / "policy.pt")

    fresh = BCPolicy(32, encoder=tiny_encoder(1), finetune_encoder=True, hidden=(16, 16))
    fresh.load_state_dict(torch.load(tmp_path / "policy.pt", weights_only=True))  # strict
    for name in ("proprio_mean", "proprio_std", "action_low", "action_high", "normaliser_fitted"):
        assert torch.equal(getattr(fresh, name), getattr(policy, name)), name
    assert bool(fresh.normaliser_fitted)
    for i in range(4):
        obs = {"image": data["image"][i].permute(1, 2, 0).numpy(), "proprio": data["proprio"][i].numpy()}
        a = policy.act(obs, generator=torch.Generator().manual_seed(i))
        b = fresh.act(obs, generator=torch.Generator().manual_seed(i))
        np.testing.assert_array_equal(a, b)


def test_act_works_on_one_observation_in_train_mode_and_restores_it():
    data = toy_data(64, seed=6)
    policy = BCPolicy(D)
    policy.fit_normaliser(data["proprio"], data["action"])
    with torch.no_grad():
        policy.loss(data)  # in train mode: moves the BatchNorm statistics off their initial values
    stats = (policy.input_norm.running_mean.clone(), policy.input_norm.running_var.clone())
    obs = {"embedding": data["embedding"][0].numpy(), "proprio": data["proprio"][0].numpy()}
    policy.train()
    a = policy.act(obs, generator=torch.Generator().manual_seed(0))  # batch of one: BatchNorm must be in eval mode
    assert policy.training  # restored
    assert torch.equal(policy.input_norm.running_mean, stats[0]) and torch.equal(policy.input_norm.running_var, stats[1])
    policy.eval()
    b = policy.act(obs, generator=torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.float32 and a.shape == (A,)
    policy.reset(seed=3)
    c = policy.act(obs)
    policy.reset(seed=3)
    np.testing.assert_array_equal(c, policy.act(obs))


def test_act_clips_to_the_env_range():
    data = toy_data(64, seed=7)
    policy = BCPolicy(D, hidden=(8,))
    policy.fit_normaliser(data["proprio"], data["action"] * 5)  # normalised +1 is +4 in env units
    with torch.no_grad():
        policy.head.mean.weight.zero_()
        policy.head.mean.bias.fill_(10.0)  # tanh -> 1: every mode's mean at the top of the range
    action = policy.act({"embedding": data["embedding"][0].numpy(), "proprio": data["proprio"][0].numpy()})
    np.testing.assert_array_equal(action, np.ones(A, dtype=np.float32))


def test_bf16_autocast_step_gives_a_finite_float32_loss():
    policy = BCPolicy(32, encoder=tiny_encoder(), finetune_encoder=True, hidden=(16,))
    data = image_data(8, seed=8)
    policy.fit_normaliser(data["proprio"], data["action"])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, info = policy.loss(data)
    assert loss.dtype == torch.float32 and math.isfinite(info["nll"])
    loss.backward()


# -- augmentation ---------------------------------------------------------------------------------
def test_augment_keeps_shape_and_range():
    images = torch.rand(5, 3, 32, 40, generator=torch.Generator().manual_seed(0))
    out = augment(images, torch.Generator().manual_seed(1))
    assert out.shape == images.shape and out.dtype == images.dtype
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0


def test_augment_is_the_identity_without_crop_or_blur():
    images = torch.rand(4, 3, 24, 32, generator=torch.Generator().manual_seed(0))
    out = augment(images, torch.Generator().manual_seed(1), AugmentConfig(crop_scale=(1.0, 1.0), blur=False))
    torch.testing.assert_close(out, images, atol=1e-5, rtol=0)


def test_augment_is_deterministic_per_generator_and_differs_per_row():
    image = torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    images = image.expand(6, -1, -1, -1).contiguous()
    a = augment(images, torch.Generator().manual_seed(5))
    b = augment(images, torch.Generator().manual_seed(5))
    c = augment(images, torch.Generator().manual_seed(6))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert not torch.equal(a[0], a[1])  # each row has its own crop and sigma


def test_crop_boxes_respect_scale_ratio_and_the_image():
    boxes = random_crop_boxes(2000, 48, 64, torch.Generator().manual_seed(0), scale=(0.9, 1.0), ratio=(1.0, 1.0))
    x0, y0, w, h = boxes.unbind(1)
    area = w * h / (48 * 64)
    assert float(area.min()) >= 0.9 - 1e-9 and float(area.max()) <= 1.0 + 1e-9
    assert float(area.min()) < 0.905 and float(area.max()) > 0.995  # the whole range is used
    torch.testing.assert_close(w / h, torch.full_like(w, 64 / 48))  # ratio 1: the image's own aspect
    assert bool(((x0 >= 0) & (y0 >= 0) & (x0 + w <= 64 + 1e-9) & (y0 + h <= 48 + 1e-9)).all())
    wide = random_crop_boxes(2000, 48, 64, torch.Generator().manual_seed(1), scale=(0.9, 1.0), ratio=(0.8, 1.25))
    x0, y0, w, h = wide.unbind(1)
    assert bool(((x0 >= 0) & (y0 >= 0) & (x0 + w <= 64 + 1e-9) & (y0 + h <= 48 + 1e-9)).all())
    relative = (w / h) / (64 / 48)
    assert float(relative.min()) < 0.9 and float(relative.max()) > 1.1  # (clipping narrows the range)


def test_resized_crop_samples_the_box_bilinearly():
    # On a ramp image (value = column index, or row index) bilinear resampling is exact, so
    # output pixel u must hold x0 + (u + 0.5) * w / W_out - 0.5.
    cols = torch.arange(32.0).expand(32, 32)
    images = torch.stack([cols, cols.T, torch.zeros(32, 32)])[None]
    box = torch.tensor([[3.0, 2.5, 20.0, 16.0]])
    out = resized_crop(images, box, size=(16, 16))
    u = torch.arange(16.0)
    torch.testing.assert_close(out[0, 0, 0], 3.0 + (u + 0.5) * 20 / 16 - 0.5, atol=1e-4, rtol=0)
    torch.testing.assert_close(out[0, 1, :, 0], 2.5 + (u + 0.5) * 16 / 16 - 0.5, atol=1e-4, rtol=0)


def test_blur_kernel_is_about_five_percent_of_the_side_odd_and_at_least_3():
    assert [blur_kernel_size(s) for s in (224, 256, 128, 64, 32, 16)] == [11, 13, 7, 3, 3, 3]


def test_gaussian_blur_of_an_impulse_is_the_normalised_kernel():
    impulse = torch.zeros(2, 3, 15, 15)
    impulse[:, :, 7, 7] = 1.0
    sigma = torch.tensor([0.8, 1.7])
    out = gaussian_blur(impulse, sigma, kernel_size=5)
    x = torch.arange(5.0) - 2
    for i, s in enumerate(sigma.tolist()):
        k = torch.exp(-(x**2) / (2 * s**2))
        k = k / k.sum()
        expected = torch.zeros(15, 15)
        expected[5:10, 5:10] = torch.outer(k, k)
        for ch in range(3):
            torch.testing.assert_close(out[i, ch], expected, atol=1e-6, rtol=0)
    constant = torch.full((1, 3, 9, 9), 0.4)
    torch.testing.assert_close(gaussian_blur(constant, torch.tensor([2.0]), 7), constant)
