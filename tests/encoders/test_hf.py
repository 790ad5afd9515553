"""Format ``hf``: folders written by ``transformers``' own ``save_pretrained``, against its forward.

Each folder is a small random ViTModel / ViTMAEModel (or the task models that wrap them under
``vit.``) saved by transformers; the reference embedding is transformers' own
``last_hidden_state[:, 0]``. Weights are re-drawn with larger scales than transformers' init
(LayerNorms away from identity, biases non-zero) so that a wrong q/k/v order, epsilon or norm
shows in the output.
"""

from __future__ import annotations

import json

import pytest
import torch

from hrp_pipeline.encoders import IMAGENET_MEAN, IMAGENET_STD, CheckpointError, load_encoder
from tests.encoders.test_checkpoints import assert_normalisation, output
from tests.encoders.test_vit import assert_close, images

transformers = pytest.importorskip("transformers")  # the test extra

SMALL = {"hidden_size": 64, "num_hidden_layers": 2, "num_attention_heads": 4, "intermediate_size": 128,
         "image_size": 32, "patch_size": 16}
MAE_DECODER = {"decoder_hidden_size": 32, "decoder_num_hidden_layers": 1, "decoder_num_attention_heads": 2,
               "decoder_intermediate_size": 64, "mask_ratio": 0.0}


def randomise(model, seed=0):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, param in model.named_parameters():
            offset = 1.0 if "layernorm" in name and name.endswith("weight") else 0.0
            param.copy_(offset + 0.2 * torch.randn(param.shape, generator=g))
    return model.eval()


def make(kind, tmp_path, seed=0, **config):
    """(saved folder, the transformers encoder that is the reference)."""
    if kind in ("ViTModel", "ViTForImageClassification"):
        cfg = transformers.ViTConfig(**{**SMALL, **config})
    else:
        cfg = transformers.ViTMAEConfig(**{**SMALL, **MAE_DECODER, **config})
    model = randomise(getattr(transformers, kind)(cfg), seed)
    folder = tmp_path / kind
    model.save_pretrained(folder)
    encoder = model.vit if hasattr(model, "vit") else model
    return folder, encoder


def reference(encoder, x):
    with torch.no_grad():
        return encoder(pixel_values=x).last_hidden_state[:, 0]


@pytest.mark.parametrize("kind, dropped", [
    ("ViTModel", {"pooler.dense.weight", "pooler.dense.bias"}),
    ("ViTForImageClassification", {"classifier.weight", "classifier.bias"}),
    ("ViTMAEModel", set()),
    ("ViTMAEForPreTraining", "decoder."),
])
def test_hf_folder_matches_transformers(tmp_path, kind, dropped):
    folder, encoder = make(kind, tmp_path)
    model = load_encoder(folder, "hf")
    assert (model.embed_dim, model.depth, model.num_heads, model.patch_size, model.image_size) == (64, 2, 4, 16, 32)
    assert model.eps == 1e-12 and model.act == "gelu" and model.qkv_bias and not model.pre_norm
    if isinstance(dropped, str):
        assert model.load_report.dropped and all(k.startswith(dropped) for k in model.load_report.dropped)
    else:
        assert set(model.load_report.dropped) == dropped
    x = images(size=32)
    assert_close(output(model, x), reference(encoder, x), atol=1e-5)
    assert_normalisation(model, IMAGENET_MEAN, IMAGENET_STD)
    # The weights file with config.json beside it loads the same.
    same = load_encoder(folder / "model.safetensors", "hf")
    torch.testing.assert_close(output(same, x), output(model, x), atol=0, rtol=0)


def test_hf_config_is_honoured(tmp_path):
    """No qkv bias, eps 1e-6, patch 8 at 48, 3 heads of 32: all from config.json."""
    folder, encoder = make("ViTModel", tmp_path, hidden_size=96, num_attention_heads=3, intermediate_size=192,
                           qkv_bias=False, layer_norm_eps=1e-6, patch_size=8, image_size=48)
    model = load_encoder(folder, "hf")
    assert (model.num_heads, model.patch_size, model.image_size, model.eps) == (3, 8, 48, 1e-6)
    assert not model.qkv_bias and model.mlp_ratio == 2.0
    x = images(size=48)
    assert_close(output(model, x), reference(encoder, x), atol=1e-5)
    # At another size the position table is interpolated (transformers' own option does not
    # antialias the same way; only shape and finiteness are checked here).
    bigger = load_encoder(folder, "hf", image_size=64)
    assert bigger.pos_embed.shape == (1, 1 + 64, 96) and bool(output(bigger, images(size=64)).isfinite().all())


def test_hf_preprocessor_normalisation(tmp_path):
    folder, _ = make("ViTModel", tmp_path)
    (folder / "preprocessor_config.json").write_text(json.dumps(
        {"do_normalize": True, "image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5]}))
    assert_normalisation(load_encoder(folder, "hf"), [0.5] * 3, [0.5] * 3)


def test_hf_exact_key_checks(tmp_path):
    import safetensors.torch

    folder, _ = make("ViTModel", tmp_path)
    weights = folder / "model.safetensors"
    state = safetensors.torch.load_file(weights)
    safetensors.torch.save_file({**state, "encoder.layer.0.attention.attention.rel_pos": torch.zeros(2)}, weights)
    with pytest.raises(CheckpointError, match=r"unexpected keys.*'encoder\.layer\.0\.attention\.attention\.rel_pos'"):
        load_encoder(folder, "hf")
    safetensors.torch.save_file({k: v for k, v in state.items() if k != "encoder.layer.1.output.dense.bias"}, weights)
    with pytest.raises(CheckpointError, match=r"missing keys: 'encoder\.layer\.1\.output\.dense\.bias'"):
        load_encoder(folder, "hf")
    safetensors.torch.save_file({k: v for k, v in state.items() if k != "encoder.layer.0.attention.attention.key.bias"},
                                weights)
    with pytest.raises(CheckpointError, match=r"missing keys: 'encoder\.layer\.0\.attention\.attention\.\{query,key,value\}\.bias'"):
        load_encoder(folder, "hf")
    safetensors.torch.save_file(state, weights)
    config = json.loads((folder / "config.json").read_text())
    # config says no qkv bias, the file has them: unexpected, named as in the file.
    (folder / "config.json").write_text(json.dumps({**config, "qkv_bias": False}))
    with pytest.raises(CheckpointError, match=r"unexpected keys.*attention\.attention\.\{query,key,value\}\.bias"):
        load_encoder(folder, "hf")
    (folder / "config.json").write_text(json.dumps({**config, "image_size": 64}))
    with pytest.raises(CheckpointError, match=r"embeddings\.position_embeddings: \(1, 5, 64\) in the file, \(1, 17, 64\)"):
        load_encoder(folder, "hf")
    (folder / "config.json").write_text(json.dumps({**config, "hidden_act": "gelu_new"}))
    with pytest.raises(CheckpointError, match="hidden_act"):
        load_encoder(folder, "hf")
    (folder / "config.json").write_text(json.dumps({**config, "model_type": "deit"}))
    with pytest.raises(CheckpointError, match="model_type"):
        load_encoder(folder, "hf")
    (folder / "config.json").unlink()
    with pytest.raises(CheckpointError, match="config.json"):
        load_encoder(folder, "hf")
