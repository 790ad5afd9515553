"""load_encoder on small random checkpoints in each public layout, against reference forwards.

Every file is built here in its public layout, with the extra keys the real files carry (MAE's
decoder and mask token, a timm classifier head, the whole CLIP text tower). The timm-layout
formats are compared with ``test_vit.ref_forward``; CLIP with ``ref_clip_forward`` below, which
runs OpenAI's visual tower in its own terms (class embedding, ``in_proj`` split into q/k/v,
QuickGELU, ln_pre, ln_post on the CLS token) straight from the CLIP-named tensors.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import safetensors.torch
import torch

from hrp_pipeline.encoders import (
    CLIP_MEAN,
    CLIP_STD,
    IMAGENET_MEAN,
    IMAGENET_STD,
    CheckpointError,
    layernorm_parameters,
    load_encoder,
    read_native_metadata,
    save_native,
)
from tests.helpers import REPO
from tests.encoders.test_vit import (
    assert_close,
    images,
    random_timm_state,
    ref_activation,
    ref_forward,
    ref_interpolate,
    ref_layer_norm,
    ref_patchify,
    ref_softmax,
)

# Width 128 so that the default head count (width / 64) is 2, not 1.
DIM, DEPTH, PATCH, IMAGE = 128, 2, 8, 32
HEADS = DIM // 64


def timm_state(**kwargs):
    return random_timm_state(dim=DIM, depth=DEPTH, patch=PATCH, image=IMAGE, **kwargs)


def mae_extras(seed=7):
    """The keys an MAE pre-training checkpoint holds beside the encoder (decoder, mask token)."""
    g = torch.Generator().manual_seed(seed)
    dec = 32
    extras = {
        "mask_token": torch.randn(1, 1, dec, generator=g),
        "decoder_embed.weight": torch.randn(dec, DIM, generator=g),
        "decoder_embed.bias": torch.randn(dec, generator=g),
        "decoder_pos_embed": torch.randn(1, 17, dec, generator=g),
        "decoder_norm.weight": torch.randn(dec, generator=g),
        "decoder_norm.bias": torch.randn(dec, generator=g),
        "decoder_pred.weight": torch.randn(3 * PATCH * PATCH, dec, generator=g),
        "decoder_pred.bias": torch.randn(3 * PATCH * PATCH, generator=g),
    }
    for name in ("norm1.weight", "norm1.bias", "attn.qkv.weight", "mlp.fc2.bias"):
        extras[f"decoder_blocks.0.{name}"] = torch.randn(dec, generator=g)
    return extras


def head(seed=8, classes=10):
    g = torch.Generator().manual_seed(seed)
    return {"head.weight": torch.randn(classes, DIM, generator=g), "head.bias": torch.randn(classes, generator=g)}


def save(obj, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".safetensors":
        safetensors.torch.save_file(obj, path)
    else:
        torch.save(obj, path)
    return path


def arch_of(model):
    return (model.embed_dim, model.depth, model.num_heads, model.patch_size, model.image_size)


def assert_normalisation(model, mean, std):
    torch.testing.assert_close(model.mean, torch.tensor(mean, dtype=torch.float32), atol=0, rtol=0)
    torch.testing.assert_close(model.std, torch.tensor(std, dtype=torch.float32), atol=0, rtol=0)


def output(model, x):
    with torch.no_grad():
        return model(x)


# ---------------------------------------------------------------------------------------------
# timm-layout formats.
# ---------------------------------------------------------------------------------------------
CASES = {
    # format: (wrapped under "model", extras in the file)
    "mae": (True, mae_extras()),
    "vc1": (True, {**mae_extras(), **head()}),
    "mvp": (True, {}),  # MVP / VC-1 files may lack the head (and the decoder)
    "dino": (False, {}),
    "hrp": (False, {}),
    "timm": (False, head()),
}


@pytest.mark.parametrize("fmt", sorted(CASES))
def test_timm_family_matches_reference(tmp_path, fmt):
    wrapped, extras = CASES[fmt]
    state = timm_state()
    file_state = {**state, **extras}
    path = save({"model": file_state, "epoch": 400} if wrapped else file_state, tmp_path / f"{fmt}.pth")
    model = load_encoder(path, fmt)
    assert arch_of(model) == (DIM, DEPTH, HEADS, PATCH, IMAGE)
    assert model.act == "gelu" and model.eps == 1e-6 and not model.pre_norm
    assert set(model.load_report.dropped) == set(extras)
    x = images()
    assert_close(output(model, x), ref_forward(x, state, HEADS))
    assert_normalisation(model, IMAGENET_MEAN, IMAGENET_STD)
    assert len(layernorm_parameters(model)) == 2 * (2 * DEPTH + 1)


def test_vc1_with_head_only_and_safetensors_files(tmp_path):
    state = timm_state()
    x = images()
    model = load_encoder(save({"model": {**state, **head()}}, tmp_path / "vc1.pth"), "vc1")
    assert_close(output(model, x), ref_forward(x, state, HEADS))
    # safetensors files are flat: no "model" wrapper even for the MAE family.
    for fmt, extras in (("mae", mae_extras()), ("timm", head()), ("dino", {})):
        path = save({**state, **extras}, tmp_path / f"{fmt}.safetensors")
        assert_close(output(load_encoder(path, fmt), x), ref_forward(x, state, HEADS))


def test_variants_read_from_the_tensors(tmp_path):
    """No patch / qkv bias, MLP ratio 2, and a num_heads override are honoured."""
    state = timm_state(patch_bias=False, qkv_bias=False, hidden=2 * DIM)
    path = save(state, tmp_path / "dino.pth")
    x = images()
    model = load_encoder(path, "dino")
    assert not model.patch_bias and not model.qkv_bias and model.mlp_ratio == 2.0
    assert_close(output(model, x), ref_forward(x, state, HEADS))
    four = load_encoder(path, "dino", num_heads=4)
    assert four.num_heads == 4
    assert_close(output(four, x), ref_forward(x, state, 4))
    assert (output(four, x) - output(model, x)).abs().max() > 1e-3


def test_width_not_multiple_of_64_needs_num_heads(tmp_path):
    state = random_timm_state(dim=96, depth=1, patch=PATCH, image=IMAGE)
    path = save(state, tmp_path / "hrp.pth")
    with pytest.raises(CheckpointError, match="num_heads"):
        load_encoder(path, "hrp")
    x = images()
    assert_close(output(load_encoder(path, "hrp", num_heads=3), x), ref_forward(x, state, 3))


# ---------------------------------------------------------------------------------------------
# Key checks and refusals.
# ---------------------------------------------------------------------------------------------
def test_unexpected_key_is_named(tmp_path):
    path = save({**timm_state(), "blocks.0.attn.rel_pos": torch.zeros(3)}, tmp_path / "timm.pth")
    with pytest.raises(CheckpointError, match=r"unexpected keys.*'blocks\.0\.attn\.rel_pos'"):
        load_encoder(path, "timm")
    # A head is a known extra for timm, not for dino:
    path = save({**timm_state(), **head()}, tmp_path / "dino.pth")
    with pytest.raises(CheckpointError, match=r"'head\.bias', 'head\.weight'"):
        load_encoder(path, "dino")


def test_missing_key_is_named(tmp_path):
    state = timm_state()
    del state["blocks.1.mlp.fc2.bias"]
    path = save({"model": state}, tmp_path / "mae.pth")
    with pytest.raises(CheckpointError, match=r"missing keys: 'blocks\.1\.mlp\.fc2\.bias'"):
        load_encoder(path, "mae")


def test_mae_needs_the_final_norm(tmp_path):
    """A global-pool fine-tuned MAE file (fc_norm, no norm) is refused, naming what is missing."""
    state = timm_state()
    state["fc_norm.weight"], state["fc_norm.bias"] = state.pop("norm.weight"), state.pop("norm.bias")
    path = save({"model": {**state, **head()}}, tmp_path / "mae.pth")
    names = r"unexpected.*'fc_norm\.bias', 'fc_norm\.weight'.*missing keys: 'norm\.bias', 'norm\.weight'.*global-pool"
    with pytest.raises(CheckpointError, match=names):
        load_encoder(path, "mae")


def test_wrapping_is_checked(tmp_path):
    state = timm_state()
    with pytest.raises(CheckpointError, match="under the key 'model'"):
        load_encoder(save(state, tmp_path / "raw.pth"), "mae")
    with pytest.raises(CheckpointError, match="use format 'mae'"):
        load_encoder(save({"model": state}, tmp_path / "wrapped.pth"), "timm")


def test_wrong_shape_is_named(tmp_path):
    state = timm_state()
    state["blocks.1.mlp.fc1.bias"] = torch.zeros(7)
    with pytest.raises(CheckpointError, match=r"blocks\.1\.mlp\.fc1\.bias: \(7,\)"):
        load_encoder(save(state, tmp_path / "timm.pth"), "timm")


class _Payload:
    """Unpickling this runs ``_touch(marker)``: the attack weights_only=True must block."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (_touch, (str(self.marker),))


def _touch(path: str) -> None:
    Path(path).write_text("code from the checkpoint ran")


def test_pickled_objects_are_refused_without_running_them(tmp_path):
    marker = tmp_path / "ran"
    path = save({"model": timm_state(), "args": _Payload(marker)}, tmp_path / "mae.pth")
    with pytest.raises(CheckpointError, match="weights_only"):
        load_encoder(path, "mae")
    assert not marker.exists()
    # Control: an unrestricted load does run it (so the check above can fail).
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_bad_arguments(tmp_path):
    path = save(timm_state(), tmp_path / "timm.pth")
    with pytest.raises(ValueError, match="unknown checkpoint format"):
        load_encoder(path, "vit")
    with pytest.raises(ValueError, match="multiple of the patch size"):
        load_encoder(path, "timm", image_size=36)
    with pytest.raises(CheckpointError, match="suffix"):
        load_encoder(save(timm_state(), tmp_path / "weights.npz"), "timm")
    with pytest.raises(FileNotFoundError):
        load_encoder(tmp_path / "absent.pth", "timm")


# ---------------------------------------------------------------------------------------------
# Position-embedding interpolation at load time.
# ---------------------------------------------------------------------------------------------
def test_load_at_the_same_size_is_identity(tmp_path):
    state = timm_state()
    model = load_encoder(save(state, tmp_path / "timm.pth"), "timm", image_size=IMAGE)
    torch.testing.assert_close(model.pos_embed.detach(), state["pos_embed"], atol=0, rtol=0)


@pytest.mark.parametrize("size", [48, 24])
def test_load_at_another_size_interpolates(tmp_path, size):
    state = timm_state()
    path = save({"model": {**state, **mae_extras()}}, tmp_path / "mae.pth")
    model = load_encoder(path, "mae", image_size=size)
    grid = size // PATCH
    assert model.image_size == size and model.grid_size == (grid, grid)
    assert model.pos_embed.shape == (1, 1 + grid * grid, DIM)
    assert model.load_report.checkpoint_image_size == IMAGE
    x = images(size=size)
    table = ref_interpolate(state["pos_embed"].double(), (4, 4), (grid, grid))
    assert_close(output(model, x), ref_forward(x, state, HEADS, pos_table=table))
    # Interpolating once at load time == interpolating at forward time.
    assert_close(output(model, x), output(load_encoder(path, "mae"), x), atol=1e-6)


# ---------------------------------------------------------------------------------------------
# OpenAI CLIP.
# ---------------------------------------------------------------------------------------------
def clip_visual_state(seed=0, out_dim=48, dtype=torch.float32):
    """OpenAI CLIP ViT visual tower (CLIP's names, no prefix) with random weights."""
    g = torch.Generator().manual_seed(seed)
    n = (IMAGE // PATCH) ** 2

    def rnd(*shape, scale=0.1, offset=0.0):
        return (offset + scale * torch.randn(*shape, generator=g)).to(dtype)

    s = {
        "conv1.weight": rnd(DIM, 3, PATCH, PATCH, scale=0.05),
        "class_embedding": rnd(DIM, scale=0.5),
        "positional_embedding": rnd(1 + n, DIM, scale=0.5),
        "ln_pre.weight": rnd(DIM, offset=1.0), "ln_pre.bias": rnd(DIM),
    }
    for i in range(DEPTH):
        p = f"transformer.resblocks.{i}."
        s[p + "ln_1.weight"], s[p + "ln_1.bias"] = rnd(DIM, offset=1.0), rnd(DIM)
        s[p + "attn.in_proj_weight"], s[p + "attn.in_proj_bias"] = rnd(3 * DIM, DIM, scale=DIM**-0.5), rnd(3 * DIM)
        s[p + "attn.out_proj.weight"], s[p + "attn.out_proj.bias"] = rnd(DIM, DIM, scale=DIM**-0.5), rnd(DIM)
        s[p + "ln_2.weight"], s[p + "ln_2.bias"] = rnd(DIM, offset=1.0), rnd(DIM)
        s[p + "mlp.c_fc.weight"], s[p + "mlp.c_fc.bias"] = rnd(4 * DIM, DIM, scale=DIM**-0.5), rnd(4 * DIM)
        s[p + "mlp.c_proj.weight"], s[p + "mlp.c_proj.bias"] = rnd(DIM, 4 * DIM, scale=(4 * DIM) ** -0.5), rnd(DIM)
    s["ln_post.weight"], s["ln_post.bias"] = rnd(DIM, offset=1.0), rnd(DIM)
    s["proj"] = rnd(DIM, out_dim, scale=DIM**-0.5)
    return s


def clip_text_state(seed=1, width=64, context=77, vocab=100):
    """The non-visual keys of a full OpenAI CLIP state dict (text tower and scalars)."""
    g = torch.Generator().manual_seed(seed)
    s = {
        "positional_embedding": torch.randn(context, width, generator=g),
        "text_projection": torch.randn(width, 48, generator=g),
        "logit_scale": torch.tensor(math.log(1 / 0.07)),
        "token_embedding.weight": torch.randn(vocab, width, generator=g),
        "ln_final.weight": torch.ones(width), "ln_final.bias": torch.zeros(width),
        "input_resolution": torch.tensor(IMAGE), "context_length": torch.tensor(context),
        "vocab_size": torch.tensor(vocab),
    }
    for name, shape in (("ln_1.weight", (width,)), ("attn.in_proj_weight", (3 * width, width)),
                        ("attn.out_proj.weight", (width, width)), ("mlp.c_fc.weight", (4 * width, width))):
        s[f"transformer.resblocks.0.{name}"] = torch.randn(*shape, generator=g)
    return s


def ref_clip_forward(x, visual, heads, pos_table=None):
    """OpenAI's VisionTransformer.forward up to ln_post (before proj), in float64."""
    s = {k: v.double() for k, v in visual.items()}
    b = x.shape[0]
    w = s["conv1.weight"]
    tokens = ref_patchify(x.double(), w.shape[-1]) @ w.reshape(w.shape[0], -1).T  # conv1 has no bias
    tokens = torch.cat([s["class_embedding"].expand(b, 1, -1), tokens], dim=1)
    tokens = tokens + (s["positional_embedding"] if pos_table is None else pos_table.double()[0])
    h = ref_layer_norm(tokens, s["ln_pre.weight"], s["ln_pre.bias"], 1e-5)
    depth = len({k.split(".")[2] for k in s if k.startswith("transformer.resblocks.")})
    for i in range(depth):
        p = f"transformer.resblocks.{i}."
        y = ref_layer_norm(h, s[p + "ln_1.weight"], s[p + "ln_1.bias"], 1e-5)
        q, k, v = (y @ s[p + "attn.in_proj_weight"].T + s[p + "attn.in_proj_bias"]).chunk(3, dim=-1)
        hd = q.shape[-1] // heads
        per_head = []
        for j in range(heads):  # nn.MultiheadAttention: head j owns columns [j*hd, (j+1)*hd)
            cols = slice(j * hd, (j + 1) * hd)
            att = ref_softmax(q[..., cols] @ k[..., cols].transpose(-1, -2) / math.sqrt(hd))
            per_head.append(att @ v[..., cols])
        h = h + torch.cat(per_head, dim=-1) @ s[p + "attn.out_proj.weight"].T + s[p + "attn.out_proj.bias"]
        y = ref_layer_norm(h, s[p + "ln_2.weight"], s[p + "ln_2.bias"], 1e-5)
        y = ref_activation(y @ s[p + "mlp.c_fc.weight"].T + s[p + "mlp.c_fc.bias"], "quick_gelu")
        h = h + y @ s[p + "mlp.c_proj.weight"].T + s[p + "mlp.c_proj.bias"]
    return ref_layer_norm(h[:, 0], s["ln_post.weight"], s["ln_post.bias"], 1e-5)


@pytest.mark.parametrize("layout", ["full", "visual_prefix_only", "no_prefix", "fp16_full"])
def test_clip_matches_reference(tmp_path, layout):
    dtype = torch.float16 if layout == "fp16_full" else torch.float32
    visual = clip_visual_state(dtype=dtype)
    text = clip_text_state()
    file_state = {
        "full": {**{f"visual.{k}": v for k, v in visual.items()}, **text},
        "fp16_full": {**{f"visual.{k}": v for k, v in visual.items()}, **{k: v.half() for k, v in text.items()}},
        "visual_prefix_only": {f"visual.{k}": v for k, v in visual.items()},
        "no_prefix": visual,
    }[layout]
    model = load_encoder(save(file_state, tmp_path / "clip.pt"), "clip")
    assert arch_of(model) == (DIM, DEPTH, HEADS, PATCH, IMAGE)
    assert model.act == "quick_gelu" and model.eps == 1e-5 and model.pre_norm and not model.patch_bias
    prefix = "" if layout == "no_prefix" else "visual."
    expected_dropped = {prefix + "proj"} | (set(text) if "full" in layout else set())
    assert set(model.load_report.dropped) == expected_dropped
    x = images()
    out = output(model, x)
    assert out.shape == (2, DIM)  # the width before proj, not proj's 48
    assert_close(out, ref_clip_forward(x, visual, HEADS))
    assert_normalisation(model, CLIP_MEAN, CLIP_STD)
    assert len(layernorm_parameters(model)) == 2 * (2 * DEPTH + 2)  # ln_pre counts


def test_clip_at_another_size(tmp_path):
    visual = clip_visual_state()
    path = save({f"visual.{k}": v for k, v in visual.items()}, tmp_path / "clip.pth")
    model = load_encoder(path, "clip", image_size=48)
    x = images(size=48)
    table = ref_interpolate(visual["positional_embedding"].double().unsqueeze(0), (4, 4), (6, 6))
    assert_close(output(model, x), ref_clip_forward(x, visual, HEADS, pos_table=table))


def test_clip_key_errors_use_clip_names(tmp_path):
    visual = clip_visual_state()
    full = {**{f"visual.{k}": v for k, v in visual.items()}, **clip_text_state()}
    broken = {k: v for k, v in full.items() if k != "visual.ln_pre.bias"}
    with pytest.raises(CheckpointError, match=r"missing keys: 'visual\.ln_pre\.bias'"):
        load_encoder(save(broken, tmp_path / "a.pt"), "clip")
    with pytest.raises(CheckpointError, match=r"unexpected keys.*'attn_pool\.weight'"):
        load_encoder(save({**full, "attn_pool.weight": torch.zeros(2)}, tmp_path / "b.pt"), "clip")
    with pytest.raises(CheckpointError, match=r"unexpected keys.*'visual\.transformer\.resblocks\.0\.attn\.qk_norm'"):
        path = save({**full, "visual.transformer.resblocks.0.attn.qk_norm": torch.zeros(2)}, tmp_path / "c.pt")
        load_encoder(path, "clip")
    # Without the prefix, text keys cannot be told apart from visual ones: they are unexpected.
    with pytest.raises(CheckpointError, match=r"unexpected keys.*'token_embedding\.weight'"):
        load_encoder(save({**visual, "token_embedding.weight": torch.zeros(2)}, tmp_path / "d.pt"), "clip")


# ---------------------------------------------------------------------------------------------
# The native format.
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["mae", "clip"])
def test_native_round_trip_is_bit_identical(tmp_path, fmt):
    if fmt == "clip":
        original = load_encoder(save(clip_visual_state(), tmp_path / "clip.pt"), "clip")
    else:
        original = load_encoder(save({"model": {**timm_state(), **mae_extras()}}, tmp_path / "mae.pth"), "mae")
    source = {"format": fmt, "path": str(tmp_path), "stage": "test"}
    directory = save_native(original, tmp_path / "native", source=source)
    assert sorted(p.name for p in directory.iterdir()) == ["encoder.json", "encoder.safetensors"]
    meta = read_native_metadata(directory)
    assert meta["format"] == "hrp-native" and meta["version"] == 1 and meta["source"] == source
    assert meta["arch"] == original.arch
    assert meta["normalisation"] == original.normalisation
    x = images()
    for path in (directory, directory / "encoder.safetensors"):
        loaded = load_encoder(path, "native")
        assert loaded.arch == original.arch and loaded.normalisation == original.normalisation
        torch.testing.assert_close(output(loaded, x), output(original, x), atol=0, rtol=0)
        for (name, a), (_, b) in zip(loaded.state_dict().items(), original.state_dict().items(), strict=True):
            assert torch.equal(a, b), name


def test_loading_draws_no_random_numbers_and_imports_no_dynamo(tmp_path):
    # The model is built on the meta device and its weights replaced: an initialisation there would
    # draw nothing, and its normal_ would import torch._dynamo (3 s of every evaluate and probe).
    directory = save_native(load_encoder(save({"model": {**timm_state(), **mae_extras()}}, tmp_path / "mae.pth"),
                                         "mae"), tmp_path / "native")
    code = ("import sys, torch; from hrp_pipeline.encoders import load_encoder; torch.manual_seed(0); "
            f"state = torch.get_rng_state(); load_encoder({str(directory)!r}, 'native'); "
            "print(torch.equal(state, torch.get_rng_state()), 'torch._dynamo' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["True", "False"]


def test_native_metadata_is_checked(tmp_path):
    model = load_encoder(save(timm_state(), tmp_path / "dino.pth"), "dino")
    directory = save_native(model, tmp_path / "native", normalisation={"mean": [0.5] * 3, "std": [0.2] * 3})
    assert_normalisation(load_encoder(directory, "native"), [0.5] * 3, [0.2] * 3)
    meta_path = directory / "encoder.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "version": 2}))
    with pytest.raises(CheckpointError, match="version 2"):
        load_encoder(directory, "native")
    meta_path.write_text(json.dumps({**meta, "arch": {**meta["arch"], "window": 7}}))
    with pytest.raises(CheckpointError, match="arch"):
        read_native_metadata(directory)
    meta_path.write_text(json.dumps({**meta, "arch": {**meta["arch"], "depth": 3}}))
    with pytest.raises(CheckpointError, match=r"missing keys: 'blocks\.2\."):
        load_encoder(directory, "native")
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="num_heads"):
        load_encoder(directory, "native", num_heads=4)
    resized = load_encoder(directory, "native", image_size=48)
    x = images(size=48)
    assert_close(output(resized, x), output(model, x), atol=1e-6)
    with pytest.raises(ValueError, match="JSON"):
        save_native(model, tmp_path / "other", source={"path": tmp_path})
