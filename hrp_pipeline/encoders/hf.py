"""Hugging Face ``transformers`` ViT folders (``config.json`` + ``model.safetensors``) to the timm layout.

:func:`read_hf` reads a ``save_pretrained`` folder of a ``vit`` or ``vit_mae`` model (without importing
``transformers``), renames its keys to timm's and checks them against ``config.json``; :func:`hf_files`
finds the folder's files.
Design notes (the key mapping, dropped keys, architecture and normalisation): docs/design.md,
section hrp_pipeline/encoders/hf.py.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import torch

from hrp_pipeline.checkpoint_files import CheckpointError, read_checkpoint
from hrp_pipeline.encoders.vit import IMAGENET_MEAN, IMAGENET_STD

__all__ = ["HF_MODEL_TYPES", "hf_files", "read_hf"]

HF_MODEL_TYPES = ("vit", "vit_mae")
HF_WEIGHTS = ("model.safetensors", "pytorch_model.bin")
#: ViTConfig's / ViTMAEConfig's defaults, for entries a config.json leaves out.
_DEFAULTS = {
    "hidden_size": 768, "num_hidden_layers": 12, "num_attention_heads": 12, "intermediate_size": 3072,
    "hidden_act": "gelu", "layer_norm_eps": 1e-12, "image_size": 224, "patch_size": 16,
    "num_channels": 3, "qkv_bias": True,
}
_TOP = {
    "embeddings.cls_token": "cls_token",
    "embeddings.position_embeddings": "pos_embed",
    "embeddings.patch_embeddings.projection.weight": "patch_embed.proj.weight",
    "embeddings.patch_embeddings.projection.bias": "patch_embed.proj.bias",
    "layernorm.weight": "norm.weight",
    "layernorm.bias": "norm.bias",
}
_LAYER = {
    "layernorm_before": "norm1", "attention.output.dense": "attn.proj", "layernorm_after": "norm2",
    "intermediate.dense": "mlp.fc1", "output.dense": "mlp.fc2",
}
_QKV = ("query", "key", "value")
_LAYER_RE = re.compile(r"encoder\.layer\.(\d+)\.(.+)\.(weight|bias)")
_DROPPED_INNER = ("pooler.dense.weight", "pooler.dense.bias", "embeddings.mask_token")
_DROPPED_OUTER = ("classifier.", "decoder.")
_PREFIX = "vit."


def hf_files(path: Path) -> tuple[Path, Path]:
    """(weights, config.json) of a transformers folder, or of its weights file."""
    folder = path if path.is_dir() else path.parent
    if path.is_dir():
        found = [folder / name for name in HF_WEIGHTS if (folder / name).is_file()]
        if not found:
            sharded = " (a sharded checkpoint is not read)" if any(folder.glob("*.index.json")) else ""
            raise CheckpointError(f"{path}: no {' or '.join(HF_WEIGHTS)} in the folder{sharded}")
        weights = found[0]
    else:
        weights = path
    config = folder / "config.json"
    if not config.is_file():
        raise CheckpointError(f"{path}: a transformers checkpoint needs its config.json beside the weights")
    return weights, config


def _square(value: object, name: str, where: str) -> int:
    if isinstance(value, (list, tuple)) and len(value) == 2 and value[0] == value[1]:
        value = value[0]
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise CheckpointError(f"{where}: config {name} must be a positive int (square), got {value!r}")
    return value


def _read_config(path: Path, where: str, num_heads: int | None) -> dict:
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path} is not valid JSON: {error}") from error
    if not isinstance(raw, dict) or raw.get("model_type") not in HF_MODEL_TYPES:
        found = raw.get("model_type") if isinstance(raw, dict) else raw
        raise CheckpointError(f"{where}: config model_type must be one of {HF_MODEL_TYPES}, got {found!r}")
    config = {**_DEFAULTS, **raw}
    if config["hidden_act"] != "gelu":
        raise CheckpointError(f"{where}: hidden_act {config['hidden_act']!r}; only 'gelu' (exact) is supported")
    if config["num_channels"] != 3:
        raise CheckpointError(f"{where}: num_channels {config['num_channels']!r}; an RGB encoder has 3")
    dim, heads = config["hidden_size"], num_heads or config["num_attention_heads"]
    if not isinstance(dim, int) or not isinstance(heads, int) or dim < 1 or heads < 1 or dim % heads:
        raise CheckpointError(f"{where}: hidden_size {dim!r} is not divisible by num_attention_heads {heads!r}")
    return {
        "embed_dim": dim, "depth": config["num_hidden_layers"], "num_heads": heads,
        "patch_size": _square(config["patch_size"], "patch_size", where),
        "image_size": _square(config["image_size"], "image_size", where),
        "mlp_ratio": config["intermediate_size"] / dim, "qkv_bias": bool(config["qkv_bias"]),
        "patch_bias": True, "pre_norm": False, "act": "gelu", "eps": float(config["layer_norm_eps"]),
    }


def _normalisation(folder: Path, where: str) -> tuple[tuple, tuple]:
    path = folder / "preprocessor_config.json"
    if not path.is_file():
        return IMAGENET_MEAN, IMAGENET_STD
    try:
        pre = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path} is not valid JSON: {error}") from error
    if not pre.get("do_normalize", True):
        return (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
    mean, std = pre.get("image_mean", IMAGENET_MEAN), pre.get("image_std", IMAGENET_STD)
    for name, values in (("image_mean", mean), ("image_std", std)):
        if not isinstance(values, (list, tuple)) or len(values) != 3:
            raise CheckpointError(f"{path}: {name} must be 3 numbers, got {values!r}")
    return tuple(map(float, mean)), tuple(map(float, std))


def to_hf_name(key: str, prefix: str) -> str:
    """The transformers name of a timm-layout key (for error messages)."""
    top = {v: k for k, v in _TOP.items()}
    if key in top:
        return prefix + top[key]
    if m := re.fullmatch(r"blocks\.(\d+)\.(.+)\.(weight|bias)", key):
        layer, part, kind = m.groups()
        if part == "attn.qkv":
            return f"{prefix}encoder.layer.{layer}.attention.attention.{{query,key,value}}.{kind}"
        inner = {v: k for k, v in _LAYER.items()}
        if part in inner:
            return f"{prefix}encoder.layer.{layer}.{inner[part]}.{kind}"
    return prefix + key


def _convert(state: dict[str, torch.Tensor], prefix: str) -> tuple[dict[str, torch.Tensor], list[str], list[str]]:
    """(timm-layout dict, dropped keys, unknown keys), key names as in the file."""
    out: dict[str, torch.Tensor] = {}
    dropped: list[str] = []
    unknown: list[str] = []
    qkv: dict[tuple[str, str], dict[str, torch.Tensor]] = {}
    for key, value in state.items():
        if not key.startswith(prefix):
            (dropped if key.startswith(_DROPPED_OUTER) else unknown).append(key)
            continue
        inner = key[len(prefix):]
        if inner in _DROPPED_INNER:
            dropped.append(key)
        elif inner in _TOP:
            out[_TOP[inner]] = value
        elif m := _LAYER_RE.fullmatch(inner):
            layer, part, kind = m.groups()
            if part.startswith("attention.attention.") and part.rsplit(".", 1)[1] in _QKV:
                qkv.setdefault((layer, kind), {})[part.rsplit(".", 1)[1]] = value
            elif part in _LAYER:
                out[f"blocks.{layer}.{_LAYER[part]}.{kind}"] = value
            else:
                unknown.append(key)
        else:
            unknown.append(key)
    for (layer, kind), parts in qkv.items():
        if set(parts) == set(_QKV):  # else the fused key stays missing and is named as missing
            out[f"blocks.{layer}.attn.qkv.{kind}"] = torch.cat([parts[p] for p in _QKV], dim=0)
    return out, dropped, unknown


def read_hf(path: Path, num_heads: int | None = None):
    """Read a transformers ViT folder.

    Returns ``(timm-layout state, arch, (mean, std), dropped keys, unknown keys, rename)``;
    ``rename`` maps a timm-layout key back to the file's name for error messages.
    """
    weights, config_path = hf_files(path)
    where = f"{path} (format 'hf')"
    arch = _read_config(config_path, where, num_heads)
    state = read_checkpoint(weights)
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise CheckpointError(f"{weights}: expected a flat state dict of tensors")
    prefix = _PREFIX if any(k.startswith(_PREFIX) for k in state) else ""
    converted, dropped, unknown = _convert(state, prefix)
    converted = {k: (v.float() if v.is_floating_point() else v) for k, v in converted.items()}
    return converted, arch, _normalisation(config_path.parent, where), dropped, unknown, lambda k: to_hf_name(k, prefix)
