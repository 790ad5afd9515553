"""VisionTransformer against an independent reference forward pass computed from raw tensors.

The reference below shares no code with ``hrp_pipeline.encoders.vit``: it reads a timm-layout
state dict by name and runs the published ViT in float64 with explicit matmuls (patches cut
out by reshaping, LayerNorm, softmax and GELU written out). ``test_checkpoints`` reuses it.
"""

from __future__ import annotations

import math
import re

import pytest
import torch
import torch.nn.functional as F

from hrp_pipeline.encoders.vit import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    VisionTransformer,
    expected_layernorm_parameters,
    layernorm_parameters,
    resize_pos_embed,
    vit,
)

# Small enough for the whole suite to run in seconds: 4x4 patches of 8 px, width 64, 2 blocks.
DIM, DEPTH, HEADS, PATCH, IMAGE = 64, 2, 4, 8, 32


# ---------------------------------------------------------------------------------------------
# The reference implementation (float64, from the raw tensors).
# ---------------------------------------------------------------------------------------------
def ref_layer_norm(x, weight, bias, eps):
    mean = x.mean(dim=-1, keepdim=True)
    var = ((x - mean) ** 2).mean(dim=-1, keepdim=True)
    return (x - mean) / torch.sqrt(var + eps) * weight + bias


def ref_activation(x, act):
    if act == "gelu":
        return 0.5 * x * (1.0 + torch.erf(x / math.sqrt(2.0)))
    assert act == "quick_gelu"
    return x / (1.0 + torch.exp(-1.702 * x))


def ref_softmax(scores):
    shifted = scores - scores.max(dim=-1, keepdim=True).values
    e = torch.exp(shifted)
    return e / e.sum(dim=-1, keepdim=True)


def ref_patchify(images, patch):
    """(B, 3, H, W) -> (B, rows * cols, 3 * patch * patch), patches row-major, pixels (c, i, j)."""
    b, c, h, w = images.shape
    rows, cols = h // patch, w // patch
    x = images.reshape(b, c, rows, patch, cols, patch).permute(0, 2, 4, 1, 3, 5)
    return x.reshape(b, rows * cols, c * patch * patch)


def ref_attention(x, w_qkv, b_qkv, w_out, b_out, heads):
    b, n, d = x.shape
    hd = d // heads
    qkv = x @ w_qkv.T + (0.0 if b_qkv is None else b_qkv)
    q, k, v = qkv[..., :d], qkv[..., d : 2 * d], qkv[..., 2 * d :]
    q, k, v = (t.reshape(b, n, heads, hd).transpose(1, 2) for t in (q, k, v))
    weights = ref_softmax(q @ k.transpose(-1, -2) / math.sqrt(hd))
    out = (weights @ v).transpose(1, 2).reshape(b, n, d)
    return out @ w_out.T + b_out


def _f64(state):
    return {k: v.detach().double() for k, v in state.items()}


def ref_interpolate(table, old_grid, new_grid):
    """Bicubic (torch's, antialiased, align_corners=False) resize of the patch part of a table."""
    cls, patches = table[:, :1], table[:, 1:]
    d = table.shape[-1]
    image = patches.reshape(old_grid[0], old_grid[1], d).permute(2, 0, 1).unsqueeze(0)
    image = F.interpolate(image, size=tuple(new_grid), mode="bicubic", align_corners=False, antialias=True)
    return torch.cat([cls, image[0].permute(1, 2, 0).reshape(1, -1, d)], dim=1)


def ref_patch_tokens(images, state, pos_table=None):
    s = _f64(state)
    w = s["patch_embed.proj.weight"]
    patch = w.shape[-1]
    tokens = ref_patchify(images.double(), patch) @ w.reshape(w.shape[0], -1).T
    if "patch_embed.proj.bias" in s:
        tokens = tokens + s["patch_embed.proj.bias"]
    table = s["pos_embed"] if pos_table is None else pos_table.double()
    return tokens + table[:, 1:]


def ref_encode(tokens, state, heads, eps=1e-6, act="gelu"):
    s = _f64(state)
    x = tokens.double()
    if "norm_pre.weight" in s:
        x = ref_layer_norm(x, s["norm_pre.weight"], s["norm_pre.bias"], eps)
    depth = 1 + max(int(m.group(1)) for k in s if (m := re.match(r"blocks\.(\d+)\.", k)))
    for i in range(depth):
        p = f"blocks.{i}."
        h = ref_layer_norm(x, s[p + "norm1.weight"], s[p + "norm1.bias"], eps)
        x = x + ref_attention(h, s[p + "attn.qkv.weight"], s.get(p + "attn.qkv.bias"),
                              s[p + "attn.proj.weight"], s[p + "attn.proj.bias"], heads)
        h = ref_layer_norm(x, s[p + "norm2.weight"], s[p + "norm2.bias"], eps)
        h = ref_activation(h @ s[p + "mlp.fc1.weight"].T + s[p + "mlp.fc1.bias"], act)
        x = x + h @ s[p + "mlp.fc2.weight"].T + s[p + "mlp.fc2.bias"]
    return ref_layer_norm(x, s["norm.weight"], s["norm.bias"], eps)


def ref_forward(images, state, heads, eps=1e-6, act="gelu", pos_table=None):
    """(B, 3, H, W) -> (B, D) float64: CLS after the final norm of a timm-layout ViT."""
    s = _f64(state)
    table = s["pos_embed"] if pos_table is None else pos_table.double()
    patches = ref_patch_tokens(images, state, table)
    cls = (s["cls_token"] + table[:, :1]).expand(images.shape[0], -1, -1)
    return ref_encode(torch.cat([cls, patches], dim=1), state, heads, eps, act)[:, 0]


def random_timm_state(
    dim=DIM, depth=DEPTH, patch=PATCH, image=IMAGE, hidden=None, *, seed=0,
    patch_bias=True, qkv_bias=True, pre_norm=False, dtype=torch.float32,
):
    """A timm-layout ViT state dict with random weights, every name written out by hand."""
    g = torch.Generator().manual_seed(seed)
    hidden = hidden or 4 * dim
    n = (image // patch) ** 2

    def rnd(*shape, scale=0.1, offset=0.0):
        return (offset + scale * torch.randn(*shape, generator=g)).to(dtype)

    s = {
        "cls_token": rnd(1, 1, dim, scale=0.5),
        "pos_embed": rnd(1, 1 + n, dim, scale=0.5),
        "patch_embed.proj.weight": rnd(dim, 3, patch, patch, scale=0.05),
    }
    if patch_bias:
        s["patch_embed.proj.bias"] = rnd(dim)
    if pre_norm:
        s["norm_pre.weight"], s["norm_pre.bias"] = rnd(dim, offset=1.0), rnd(dim)
    for i in range(depth):
        p = f"blocks.{i}."
        s[p + "norm1.weight"], s[p + "norm1.bias"] = rnd(dim, offset=1.0), rnd(dim)
        s[p + "attn.qkv.weight"] = rnd(3 * dim, dim, scale=dim**-0.5)
        if qkv_bias:
            s[p + "attn.qkv.bias"] = rnd(3 * dim)
        s[p + "attn.proj.weight"], s[p + "attn.proj.bias"] = rnd(dim, dim, scale=dim**-0.5), rnd(dim)
        s[p + "norm2.weight"], s[p + "norm2.bias"] = rnd(dim, offset=1.0), rnd(dim)
        s[p + "mlp.fc1.weight"], s[p + "mlp.fc1.bias"] = rnd(hidden, dim, scale=dim**-0.5), rnd(hidden)
        s[p + "mlp.fc2.weight"], s[p + "mlp.fc2.bias"] = rnd(dim, hidden, scale=hidden**-0.5), rnd(dim)
    s["norm.weight"], s["norm.bias"] = rnd(dim, offset=1.0), rnd(dim)
    return s


def images(batch=2, size=IMAGE, seed=1, width=None):
    return torch.randn(batch, 3, size, width or size, generator=torch.Generator().manual_seed(seed))


def assert_close(actual, expected, atol=1e-5):
    torch.testing.assert_close(actual.double(), expected.double(), atol=atol, rtol=1e-5)


def small_model(state=None, **kwargs):
    kwargs = {"embed_dim": DIM, "depth": DEPTH, "num_heads": HEADS, "patch_size": PATCH, "image_size": IMAGE, **kwargs}
    model = VisionTransformer(**kwargs)
    if state is not None:
        model.load_state_dict(state, strict=True)
    return model


# ---------------------------------------------------------------------------------------------
# Names, forward pass, pieces.
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", [{}, {"pre_norm": True}, {"patch_bias": False, "qkv_bias": False}])
def test_state_dict_has_timm_names_and_shapes(variant):
    expected = random_timm_state(**variant)
    model = small_model(**variant)
    got = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert got == {k: tuple(v.shape) for k, v in expected.items()}
    assert "mean" not in got and "std" not in got  # normalisation is not part of the weights


@pytest.mark.parametrize(
    "variant, act, eps",
    [
        ({}, "gelu", 1e-6),
        ({"pre_norm": True, "patch_bias": False}, "quick_gelu", 1e-5),
        ({"qkv_bias": False}, "gelu", 1e-6),
    ],
)
def test_forward_matches_reference(variant, act, eps):
    state = random_timm_state(**variant)
    model = small_model(state, act=act, eps=eps, **variant)
    x = images()
    with torch.no_grad():
        out = model(x)
    assert out.shape == (2, DIM) and out.dtype == torch.float32
    assert_close(out, ref_forward(x, state, HEADS, eps=eps, act=act))


def test_heads_matter():
    """A wrong head count gives a different output: the reference comparison can fail."""
    state = random_timm_state()
    with torch.no_grad():
        out = small_model(state, num_heads=2)(images())
    assert (out.double() - ref_forward(images(), state, HEADS)).abs().max() > 1e-3


def test_mlp_ratio_sets_hidden_width():
    state = random_timm_state(hidden=96)
    model = small_model(state, mlp_ratio=1.5)
    with torch.no_grad():
        assert_close(model(images()), ref_forward(images(), state, HEADS))


def test_pieces_compose_to_forward_and_encode_token_subsets():
    state = random_timm_state(pre_norm=True)
    model = small_model(state, pre_norm=True)
    x = images()
    with torch.no_grad():
        patches = model.patch_tokens(x)
        cls = model.cls_token_with_pos()
        assert model.num_patches == 16 and model.grid_size == (4, 4)
        assert patches.shape == (2, 16, DIM) and cls.shape == (1, 1, DIM)
        assert_close(patches, ref_patch_tokens(x, state))
        assert_close(cls, state["cls_token"] + state["pos_embed"][:, :1])
        # MAE-style: CLS plus a random quarter of the patches, encoded on their own.
        keep = torch.randperm(16, generator=torch.Generator().manual_seed(3))[:4]
        tokens = torch.cat([cls.expand(2, -1, -1), patches[:, keep]], dim=1)
        encoded = model.encode_tokens(tokens)
        assert encoded.shape == (2, 5, DIM)
        ref_tokens = torch.cat([cls.double().expand(2, -1, -1), ref_patch_tokens(x, state)[:, keep]], dim=1)
        assert_close(encoded, ref_encode(ref_tokens, state, HEADS))
        full = torch.cat([cls.expand(2, -1, -1), patches], dim=1)
        torch.testing.assert_close(model.encode_tokens(full)[:, 0], model(x), atol=0, rtol=0)


def test_normalise_and_buffers():
    model = small_model()
    batch = torch.rand(2, 3, IMAGE, IMAGE)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    torch.testing.assert_close(model.normalise(batch), (batch - mean) / std)
    model.set_normalisation((0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    torch.testing.assert_close(model.normalise(batch), (batch - 0.5) / 0.25)
    assert model.normalisation == {"mean": [0.5] * 3, "std": [0.25] * 3}
    with pytest.raises(ValueError):
        model.set_normalisation((0.5, 0.5), (1.0, 1.0))


def test_bf16_autocast_forward_is_close():
    state = random_timm_state()
    model = small_model(state)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(images())
    assert_close(out.float(), ref_forward(images(), state, HEADS), atol=0.15)


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="multiple of the patch size"):
        small_model()(images(size=36))
    with pytest.raises(ValueError, match="multiple of patch_size"):
        small_model(image_size=36)
    with pytest.raises(ValueError, match="divisible"):
        small_model(num_heads=5)
    with pytest.raises(ValueError, match="act"):
        small_model(act="relu")
    with pytest.raises(ValueError, match="unknown ViT size"):
        vit("huge")


# ---------------------------------------------------------------------------------------------
# Position-embedding interpolation.
# ---------------------------------------------------------------------------------------------
def test_resize_pos_embed_identity_when_grids_match():
    table = random_timm_state()["pos_embed"]
    assert resize_pos_embed(table, (4, 4)) is table
    assert resize_pos_embed(table, 4) is table


@pytest.mark.parametrize("new_grid", [(6, 6), (3, 3), (2, 5), (7, 4)])
def test_resize_pos_embed_matches_bicubic_of_the_grid(new_grid):
    table = random_timm_state()["pos_embed"]
    out = resize_pos_embed(table, new_grid)
    assert out.shape == (1, 1 + new_grid[0] * new_grid[1], DIM)
    torch.testing.assert_close(out[:, :1], table[:, :1], atol=0, rtol=0)  # CLS kept exactly
    assert_close(out, ref_interpolate(table.double(), (4, 4), new_grid), atol=1e-6)


def test_resize_pos_embed_keeps_rows_and_columns_apart():
    """A table that varies only down the rows stays constant along each row of the new grid,
    and increases down the rows: the grid is read row-major, rows first."""
    rows = torch.arange(4, dtype=torch.float64).repeat_interleave(4)  # row index of each patch
    table = torch.cat([torch.full((1, 1, 3), -7.0, dtype=torch.float64),
                       rows.view(1, 16, 1).expand(1, 16, 3)], dim=1)
    out = resize_pos_embed(table, (8, 3))[0, 1:, 0].reshape(8, 3)
    torch.testing.assert_close(out, out[:, :1].expand(8, 3))
    assert bool((out[1:, 0] > out[:-1, 0]).all())
    assert float(out[0, 0]) < 0.5 < 2.5 < float(out[-1, 0])


def test_resize_pos_embed_half_precision_and_errors():
    table = random_timm_state()["pos_embed"]
    out = resize_pos_embed(table.to(torch.bfloat16), (6, 6))
    assert out.dtype == torch.bfloat16
    assert_close(out.float(), resize_pos_embed(table, (6, 6)), atol=0.05)
    with pytest.raises(ValueError, match="square"):
        resize_pos_embed(table[:, :-1], (6, 6))
    with pytest.raises(ValueError, match="old_grid"):
        resize_pos_embed(table, (6, 6), old_grid=(3, 4))


@pytest.mark.parametrize("size", [(48, 48), (24, 24), (32, 48)])
def test_forward_at_another_size_uses_interpolated_table(size):
    state = random_timm_state()
    model = small_model(state)
    x = images(size=size[0], width=size[1])
    grid = (size[0] // PATCH, size[1] // PATCH)
    table = ref_interpolate(state["pos_embed"].double(), (4, 4), grid)
    with torch.no_grad():
        out = model(x)
        assert model.patch_tokens(x).shape == (2, grid[0] * grid[1], DIM)
    assert_close(out, ref_forward(x, state, HEADS, pos_table=table))


def test_interpolated_table_cache_follows_parameter_updates():
    state = random_timm_state()
    model = small_model(state).eval()
    x = images(size=48)
    with torch.inference_mode():
        first = model(x)
        torch.testing.assert_close(model(x), first, atol=0, rtol=0)
    # (A random change: a constant shift of every channel would vanish in the LayerNorms.)
    delta = 0.3 * torch.randn(state["pos_embed"].shape, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        model.pos_embed.add_(delta)  # what an optimiser step does: in place
    new_table = ref_interpolate(state["pos_embed"].double() + delta, (4, 4), (6, 6))
    with torch.no_grad():
        second = model(x)
    assert (second - first).abs().max() > 1e-2
    assert_close(second, ref_forward(x, {**state, "pos_embed": state["pos_embed"] + delta}, HEADS, pos_table=new_table))
    model.load_state_dict(state)  # loading also invalidates the cache
    with torch.no_grad():
        assert_close(model(x), first, atol=1e-6)


def test_gradients_flow_through_the_interpolated_table():
    state = random_timm_state()
    model = small_model(state)
    x = images(size=48)
    for _ in range(2):  # a cached graph would fail on the second backward
        model.zero_grad()
        model(x).square().sum().backward()
    table = state["pos_embed"].double().requires_grad_(True)
    ref_table = ref_interpolate(table, (4, 4), (6, 6))
    ref_forward(x, {**state, "pos_embed": table}, HEADS, pos_table=ref_table).square().sum().backward()
    assert model.pos_embed.grad.abs().max() > 0
    assert_close(model.pos_embed.grad, table.grad, atol=1e-4)


# ---------------------------------------------------------------------------------------------
# Sizes, LayerNorm selection.
# ---------------------------------------------------------------------------------------------
def _param_count_by_hand(dim, depth, patch=16, image=224):
    """Parameters of a timm ViT without head, counted from the architecture by hand."""
    n = (image // patch) ** 2
    block = 4 * dim + (3 * dim * dim + 3 * dim) + (dim * dim + dim) + (4 * dim * dim + 4 * dim) + (4 * dim * dim + dim)
    return (3 * patch * patch * dim + dim) + dim + (1 + n) * dim + depth * block + 2 * dim


@pytest.mark.parametrize("size, dim, heads", [("tiny", 192, 3), ("small", 384, 6), ("base", 768, 12)])
def test_factory_sizes_and_layernorm_count(size, dim, heads):
    with torch.device("meta"):  # no memory for the real weights
        model = vit(size)
        clip_like = vit(size, pre_norm=True, patch_bias=False)
    assert (model.embed_dim, model.depth, model.num_heads, model.image_size) == (dim, 12, heads, 224)
    assert sum(p.numel() for p in model.parameters()) == _param_count_by_hand(dim, 12)
    if size == "base":  # timm's vit_base_patch16_224 has 86,567,656 with its 1000-class head
        assert sum(p.numel() for p in model.parameters()) == 86_567_656 - (768 * 1000 + 1000)
    ln = layernorm_parameters(model)
    assert len(ln) == 50 == expected_layernorm_parameters(12) == 2 * model.num_layernorms
    assert len(layernorm_parameters(clip_like)) == 52 == expected_layernorm_parameters(12, pre_norm=True)
    # Selected by type; the same set by name, to check the type-based selection:
    by_name = {id(p) for name, p in clip_like.named_parameters()
               if re.fullmatch(r"(blocks\.\d+\.norm[12]|norm|norm_pre)\.(weight|bias)", name)}
    assert {id(p) for p in layernorm_parameters(clip_like)} == by_name


def test_layernorm_parameters_of_a_wrapper_and_training_only_them():
    model = small_model(random_timm_state())
    wrapper = torch.nn.Sequential(model, torch.nn.LayerNorm(DIM), torch.nn.Linear(DIM, 2))
    assert len(layernorm_parameters(wrapper)) == 2 * model.num_layernorms + 2
    for p in model.parameters():
        p.requires_grad_(False)
    params = layernorm_parameters(model)
    for p in params:
        p.requires_grad_(True)
    assert len(params) == expected_layernorm_parameters(DEPTH)
    model(images()).sum().backward()
    assert all(p.grad is not None for p in params)
    assert model.blocks[0].attn.qkv.weight.grad is None


def test_pools_read_the_final_tokens_and_survive_the_native_format(tmp_path):
    """cls: the CLS token; mean: the mean patch token; grid2: the patch tokens averaged per 2 x 2
    quadrant of the grid (4 D); grid2kp: grid2, then each channel's soft-argmax x and y over the
    grid (6 D). The pool travels in the native metadata (not a weight)."""
    from hrp_pipeline.encoders.checkpoints import load_encoder, save_native

    torch.manual_seed(0)
    model = VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=64).eval()
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        patches = model.patch_tokens(x)
        cls = model.cls_token_with_pos().expand(2, -1, -1)
        tokens = model.encode_tokens(torch.cat([cls, patches], 1))
        assert torch.equal(model(x), tokens[:, 0]) and model.out_dim == 32
        model.pool = "mean"
        torch.testing.assert_close(model(x), tokens[:, 1:].mean(1))
        model.pool = "grid2"
        grid = tokens[:, 1:].reshape(2, 4, 4, 32)  # row-major 4 x 4 patch grid
        quadrants = [grid[:, :2, :2], grid[:, :2, 2:], grid[:, 2:, :2], grid[:, 2:, 2:]]
        expected = torch.stack([q.mean(dim=(1, 2)) for q in quadrants], dim=2).flatten(1)  # channel-major
        out = model(x)
        assert out.shape == (2, 128) and model.out_dim == 128
        torch.testing.assert_close(out, expected)
        model.pool = "grid2kp"
        out = model(x)
        assert out.shape == (2, 192) and model.out_dim == 192
        torch.testing.assert_close(out[:, :128], expected)
        weights = torch.softmax(grid.reshape(2, 16, 32), dim=1).reshape(2, 4, 4, 32)  # over the 16 cells
        centres = torch.tensor([-1.0, -1 / 3, 1 / 3, 1.0])
        torch.testing.assert_close(out[:, 128:160], (weights.sum(1) * centres[None, :, None]).sum(1))  # x: columns
        torch.testing.assert_close(out[:, 160:], (weights.sum(2) * centres[None, :, None]).sum(1))  # y: rows
    save_native(model, tmp_path / "enc")
    loaded = load_encoder(tmp_path / "enc", "native")
    assert loaded.pool == "grid2kp" and loaded.out_dim == 192
    with pytest.raises(ValueError, match="pool must be one of"):
        model.pool = "max"


def test_spatial_soft_argmax_finds_a_peak():
    """A channel whose one strong cell dominates reads that cell's centre; a flat channel the middle."""
    from hrp_pipeline.encoders.vit import spatial_soft_argmax

    maps = torch.zeros(1, 2, 3, 5)
    maps[0, 0, 2, 4] = 50.0  # bottom-right cell of channel 0; channel 1 stays flat
    out = spatial_soft_argmax(maps)
    torch.testing.assert_close(out, torch.tensor([[1.0, 0.0, 1.0, 0.0]]))


def _attention_ops(model: torch.nn.Module, x: torch.Tensor, train: bool) -> set[str]:
    from torch.profiler import profile

    with profile() as prof:
        if train:
            model(x).sum().backward()
        else:
            with torch.no_grad():
                model(x)
    return {e.key for e in prof.key_averages() if "scaled_dot_product" in e.key}


def test_training_on_cpu_runs_the_math_attention_kernel_and_embedding_the_flash_kernel():
    # attention_kernels: a CPU step with gradients takes the math kernel (its backward is the fast
    # one at these lengths), embedding without gradients the kernel PyTorch picks (flash).
    torch.manual_seed(0)
    model = vit("tiny", image_size=32)
    x = torch.randn(2, 3, 32, 32)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        trained = _attention_ops(model, x, train=True)
        embedded = _attention_ops(model, x, train=False)
    assert not any("flash" in op for op in trained) and "aten::_scaled_dot_product_attention_math" in trained
    assert any("flash" in op for op in embedded)


def test_mae_decoder_trains_with_the_math_attention_kernel():
    from torch.profiler import profile

    from hrp_pipeline.pretrain.mae import MAE, random_masking

    torch.manual_seed(0)
    encoder = vit("tiny", image_size=32)
    mae = MAE(encoder, decoder_dim=32, decoder_depth=1, decoder_heads=2)
    pixels = torch.rand(2, 3, 32, 32)
    keep, mask = random_masking(encoder.num_patches, 2, 0.75, torch.Generator().manual_seed(0))
    with profile() as prof, torch.autocast("cpu", dtype=torch.bfloat16):
        mae(encoder.normalise(pixels), keep, mask, pixels).backward()
    ops = {e.key: e.count for e in prof.key_averages() if "scaled_dot_product" in e.key}
    assert not any("flash" in op for op in ops)
    assert ops["aten::_scaled_dot_product_attention_math"] == len(encoder.blocks) + 1  # and the decoder's layer


def test_math_kernel_gradients_match_the_flash_kernel():
    from torch.nn.attention import SDPBackend, sdpa_kernel

    torch.manual_seed(0)
    q, k, v = (torch.randn(2, 3, 13, 64, requires_grad=True) for _ in range(3))
    grads = []
    for backend in (SDPBackend.FLASH_ATTENTION, SDPBackend.MATH):
        with sdpa_kernel(backend):
            out = F.scaled_dot_product_attention(q, k, v)
        grads.append((out, *torch.autograd.grad(out.square().sum(), (q, k, v))))
    for flash, math_ in zip(*grads):
        torch.testing.assert_close(flash, math_, rtol=1e-4, atol=1e-5)
