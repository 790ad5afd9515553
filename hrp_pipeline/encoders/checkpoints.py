"""Load the paper's encoders from their public checkpoint files into :class:`VisionTransformer`.

``load_encoder(path, format)`` (a format of :data:`FORMATS`: mae, vc1, mvp, dino, hrp, timm, clip,
hf, native) returns a module mapping a normalised batch ``(B, 3, H, W)`` to ``(B, D)``, with the
mean/std its weights expect. The architecture is read from the tensors (heads: ``width / 64``
unless given); every key is used or a known extra, else :class:`CheckpointError` names it; no code
stored in a file is ever run (:mod:`.files`). The layout each format accepts: docs/real-data.md,
section 2 ("Checkpoint layouts").
"""

from __future__ import annotations

import fnmatch
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch

from hrp_pipeline.checkpoint_files import CheckpointError, TorchScriptState, read_checkpoint
from hrp_pipeline.encoders.hf import read_hf
from hrp_pipeline.encoders.native import NATIVE_FORMAT, NATIVE_VERSION, _native_paths, read_native_metadata, save_native
from hrp_pipeline.encoders.vit import IMAGENET_MEAN, IMAGENET_STD, VisionTransformer, resize_pos_embed

__all__ = [
    "CLIP_MEAN", "CLIP_STD", "CheckpointError", "FORMATS", "LoadReport", "NATIVE_FORMAT",
    "NATIVE_VERSION", "load_encoder", "read_checkpoint", "read_native_metadata", "save_native",
]

#: OpenAI CLIP's input statistics (RGB).
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)

_ANCHORS = ("cls_token", "pos_embed", "patch_embed.proj.weight", "blocks.0.mlp.fc1.weight")
#: At most this many keys are named in one error message.
_MAX_NAMED = 25


@dataclass(frozen=True)
class _Layout:
    wrapped: bool  # pickled files hold the state dict under "model"
    extras: tuple[str, ...]  # fnmatch patterns of known keys that are dropped (each optional)
    hint: str = ""


_MAE_EXTRAS = ("decoder_*", "mask_token")
_HEAD = ("head.*",)  # a classifier head (timm: head.weight, head.bias)
_GLOBAL_POOL_HINT = (
    " A file with 'fc_norm' and no 'norm' comes from global-pool fine-tuning, not MAE "
    "pre-training: its CLS token after 'norm' is not defined."
)
_TIMM_LAYOUTS: dict[str, _Layout] = {
    "mae": _Layout(True, _MAE_EXTRAS, _GLOBAL_POOL_HINT),
    "vc1": _Layout(True, _MAE_EXTRAS + _HEAD, _GLOBAL_POOL_HINT),
    "mvp": _Layout(True, _MAE_EXTRAS + _HEAD, _GLOBAL_POOL_HINT),
    "dino": _Layout(False, ()),
    "hrp": _Layout(False, ()),
    "timm": _Layout(False, _HEAD),
}

#: Keys of a full OpenAI CLIP state dict outside ``visual.``: the text tower and the scalars
#: that OpenAI's TorchScript files store beside the weights.
_CLIP_TEXT_KEYS = (
    "positional_embedding", "text_projection", "logit_scale", "token_embedding.*", "ln_final.*",
    "transformer.*", "input_resolution", "context_length", "vocab_size",
)
_CLIP_TOP = {
    "conv1.weight": "patch_embed.proj.weight",
    "ln_pre.weight": "norm_pre.weight",
    "ln_pre.bias": "norm_pre.bias",
    "ln_post.weight": "norm.weight",
    "ln_post.bias": "norm.bias",
}
_CLIP_BLOCK = {
    "ln_1.weight": "norm1.weight",
    "ln_1.bias": "norm1.bias",
    "attn.in_proj_weight": "attn.qkv.weight",
    "attn.in_proj_bias": "attn.qkv.bias",
    "attn.out_proj.weight": "attn.proj.weight",
    "attn.out_proj.bias": "attn.proj.bias",
    "ln_2.weight": "norm2.weight",
    "ln_2.bias": "norm2.bias",
    "mlp.c_fc.weight": "mlp.fc1.weight",
    "mlp.c_fc.bias": "mlp.fc1.bias",
    "mlp.c_proj.weight": "mlp.fc2.weight",
    "mlp.c_proj.bias": "mlp.fc2.bias",
}
_CLIP_BLOCK_RE = re.compile(r"transformer\.resblocks\.(\d+)\.(.+)")
_TIMM_BLOCK_RE = re.compile(r"blocks\.(\d+)\.(.+)")

FORMATS = (*_TIMM_LAYOUTS, "clip", "hf", "native")


@dataclass(frozen=True)
class LoadReport:
    """What :func:`load_encoder` did: attached to the returned model as ``load_report``."""

    path: str
    format: str
    dropped: tuple[str, ...]  # keys of the file that were known extras, as named in the file
    arch: dict
    checkpoint_image_size: int  # the image size the file's position table was made for
    #: entries that hold no weights and were not read: a training checkpoint's top-level keys
    #: beside ``model`` (optimizer, epoch, scaler, args), a TorchScript archive's attributes
    ignored: tuple[str, ...] = ()


# ---------------------------------------------------------------------------------------------
# Key helpers.
# ---------------------------------------------------------------------------------------------
def _natural(key: str) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", key)]


def _named(keys) -> str:
    keys = sorted(keys, key=_natural)
    shown = ", ".join(repr(k) for k in keys[:_MAX_NAMED])
    return shown + (f", ... and {len(keys) - _MAX_NAMED} more" if len(keys) > _MAX_NAMED else "")


def _matches(key: str, patterns: tuple[str, ...]) -> bool:
    return any(fnmatch.fnmatchcase(key, pattern) for pattern in patterns)


def _tensor_dict(obj: object, where: str) -> dict[str, torch.Tensor]:
    if not isinstance(obj, Mapping):
        raise CheckpointError(f"{where}: expected a state dict (a mapping of names to tensors), got {type(obj).__name__}")
    bad = [str(k) for k, v in obj.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        hint = ""
        if "model" in bad and isinstance(obj.get("model"), Mapping):
            hint = " It wraps a state dict under 'model': use format 'mae', 'vc1' or 'mvp'."
        raise CheckpointError(f"{where}: entries that are not tensors: {_named(bad)}.{hint}")
    return {k: (v.float() if v.is_floating_point() else v) for k, v in obj.items()}


def _unwrap(obj: object, path: Path, fmt: str, wrapped: bool) -> tuple[dict[str, torch.Tensor], tuple[str, ...]]:
    """(state dict, names of the file's entries that hold no weights and were not read).

    A TorchScript archive gives its module's tensors (its non-tensor attributes are ignored); a
    wrapped layout's pickle gives ``obj["model"]`` (a training checkpoint's ``optimizer``,
    ``epoch``, ``scaler``, ``args``, ... are ignored); anything else is the state dict itself.
    """
    where = f"{path} (format {fmt!r})"
    if isinstance(obj, TorchScriptState):
        return _tensor_dict(obj.tensors, where), tuple(sorted(obj.attributes, key=_natural))
    ignored: tuple[str, ...] = ()
    if wrapped and path.suffix.lower() != ".safetensors":
        if not isinstance(obj, Mapping) or "model" not in obj:
            found = _named(map(str, obj)) if isinstance(obj, Mapping) else type(obj).__name__
            raise CheckpointError(
                f"{where}: expected the state dict under the key 'model' (the MAE layout); found "
                f"{found}. A raw timm-layout state dict loads with format 'timm', 'dino' or 'hrp'."
            )
        ignored = tuple(sorted((str(k) for k in obj if k != "model"), key=_natural))
        obj = obj["model"]
    return _tensor_dict(obj, where), ignored


def _key_error(where: str, missing=(), unexpected=(), hint: str = "") -> CheckpointError:
    parts = []
    if unexpected:
        parts.append(f"unexpected keys (neither used nor known extras): {_named(unexpected)}")
    if missing:
        parts.append(f"missing keys: {_named(missing)}")
    return CheckpointError(f"{where}: " + "; ".join(parts) + "." + (hint if missing else ""))


# ---------------------------------------------------------------------------------------------
# Architecture from tensors, and the strict load.
# ---------------------------------------------------------------------------------------------
def _infer_arch(state: dict[str, torch.Tensor], num_heads: int | None, where: str, **fixed) -> dict:
    """VisionTransformer arguments read from a timm-layout state dict (``fixed`` = act, eps, ...)."""
    cls, pos, patch = state["cls_token"], state["pos_embed"], state["patch_embed.proj.weight"]
    if cls.ndim != 3 or cls.shape[:2] != (1, 1):
        raise CheckpointError(f"{where}: cls_token must be (1, 1, D), got {tuple(cls.shape)}")
    dim = cls.shape[2]
    if patch.ndim != 4 or patch.shape[:2] != (dim, 3) or patch.shape[2] != patch.shape[3]:
        raise CheckpointError(f"{where}: patch embedding weight must be ({dim}, 3, p, p), got {tuple(patch.shape)}")
    if pos.ndim != 3 or pos.shape[0] != 1 or pos.shape[2] != dim:
        raise CheckpointError(f"{where}: pos_embed must be (1, 1 + N, {dim}), got {tuple(pos.shape)}")
    n_patches = pos.shape[1] - 1
    side = math.isqrt(max(n_patches, 0))
    if n_patches < 1 or side * side != n_patches:
        raise CheckpointError(f"{where}: pos_embed holds {n_patches} patch entries, not a square grid")
    depth = 1 + max(int(m.group(1)) for k in state if (m := _TIMM_BLOCK_RE.match(k)))
    if num_heads is None:
        if dim % 64:
            raise CheckpointError(
                f"{where}: cannot infer the number of heads of a width-{dim} ViT (not a multiple of "
                f"64, the usual head width): pass num_heads="
            )
        num_heads = dim // 64
    patch_size = patch.shape[2]
    return {
        "embed_dim": dim, "depth": depth, "num_heads": num_heads, "patch_size": patch_size,
        "image_size": side * patch_size,
        "mlp_ratio": state["blocks.0.mlp.fc1.weight"].shape[0] / dim,
        "qkv_bias": "blocks.0.attn.qkv.bias" in state,
        "patch_bias": "patch_embed.proj.bias" in state,
        "pre_norm": "norm_pre.weight" in state,
        **fixed,
    }


def _build(
    state: dict[str, torch.Tensor],
    arch: dict,
    normalisation: tuple,
    where: str,
    image_size: int | None,
    hint: str = "",
    rename=lambda key: key,
) -> VisionTransformer:
    """Check ``state`` against the model ``arch`` describes (exact keys, shapes), load it."""
    checkpoint_image = arch["image_size"]
    if image_size is not None:
        if not isinstance(image_size, int) or image_size < 1 or image_size % arch["patch_size"]:
            raise ValueError(
                f"image_size must be a positive multiple of the patch size {arch['patch_size']}, got {image_size!r}"
            )
        arch = {**arch, "image_size": image_size}
    try:
        with torch.device("meta"):
            model = VisionTransformer(**arch, mean=normalisation[0], std=normalisation[1])
    except ValueError as error:
        raise CheckpointError(f"{where}: inconsistent architecture {arch}: {error}") from error
    expected = model.state_dict()
    missing = set(expected) - set(state)
    unexpected = set(state) - set(expected)
    if missing or unexpected:
        raise _key_error(where, map(rename, missing), map(rename, unexpected), hint)
    if image_size is not None and image_size != checkpoint_image:
        state = {**state, "pos_embed": resize_pos_embed(state["pos_embed"], model.grid_size)}
    wrong = [f"{rename(k)}: {tuple(state[k].shape)} in the file, {tuple(v.shape)} expected"
             for k, v in expected.items() if state[k].shape != v.shape]
    if wrong:
        raise CheckpointError(f"{where}: tensors of the wrong shape: " + "; ".join(wrong[:_MAX_NAMED]))
    model.load_state_dict({k: v.contiguous() for k, v in state.items()}, strict=True, assign=True)
    return model


def _missing_anchors(state: dict, rename=lambda key: key) -> list[str]:
    return [rename(k) for k in _ANCHORS if k not in state]


def _load_timm_family(path: Path, fmt: str, image_size: int | None, num_heads: int | None) -> VisionTransformer:
    layout = _TIMM_LAYOUTS[fmt]
    where = f"{path} (format {fmt!r})"
    state, ignored = _unwrap(read_checkpoint(path), path, fmt, layout.wrapped)
    dropped = tuple(sorted((k for k in state if _matches(k, layout.extras)), key=_natural))
    state = {k: v for k, v in state.items() if k not in dropped}
    if anchors := _missing_anchors(state):
        raise _key_error(where, anchors, hint=layout.hint)
    arch = _infer_arch(state, num_heads, where, act="gelu", eps=1e-6)
    model = _build(state, arch, (IMAGENET_MEAN, IMAGENET_STD), where, image_size, layout.hint)
    model.load_report = LoadReport(str(path), fmt, dropped, model.arch, arch["image_size"], ignored)
    return model


# ---------------------------------------------------------------------------------------------
# OpenAI CLIP.
# ---------------------------------------------------------------------------------------------
def _clip_to_timm(visual: dict[str, torch.Tensor], where: str) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Rename a CLIP visual tower (no prefix, ``proj`` removed) to the timm layout.

    Returns the converted dict and the visual keys that have no timm counterpart.
    """
    out: dict[str, torch.Tensor] = {}
    unknown: list[str] = []
    for key, value in visual.items():
        if key == "class_embedding":
            if value.ndim != 1:
                raise CheckpointError(f"{where}: class_embedding must be (D,), got {tuple(value.shape)}")
            out["cls_token"] = value.reshape(1, 1, -1)
        elif key == "positional_embedding":
            if value.ndim != 2:
                raise CheckpointError(f"{where}: positional_embedding must be (1 + N, D), got {tuple(value.shape)}")
            out["pos_embed"] = value.unsqueeze(0)
        elif key in _CLIP_TOP:
            out[_CLIP_TOP[key]] = value
        elif (m := _CLIP_BLOCK_RE.fullmatch(key)) and m.group(2) in _CLIP_BLOCK:
            out[f"blocks.{m.group(1)}.{_CLIP_BLOCK[m.group(2)]}"] = value
        else:
            unknown.append(key)
    return out, unknown


def _timm_to_clip_name(key: str, prefix: str) -> str:
    """The CLIP name of a timm-layout key (for error messages)."""
    top = {v: k for k, v in _CLIP_TOP.items()} | {"cls_token": "class_embedding", "pos_embed": "positional_embedding"}
    if key in top:
        return prefix + top[key]
    if m := _TIMM_BLOCK_RE.fullmatch(key):
        block = {v: k for k, v in _CLIP_BLOCK.items()}
        if m.group(2) in block:
            return f"{prefix}transformer.resblocks.{m.group(1)}.{block[m.group(2)]}"
    return prefix + key


def _load_clip(path: Path, image_size: int | None, num_heads: int | None) -> VisionTransformer:
    where = f"{path} (format 'clip')"
    state, ignored = _unwrap(read_checkpoint(path), path, "clip", wrapped=False)
    prefix = "visual." if any(k.startswith("visual.") for k in state) else ""
    if prefix:
        visual = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        others = [k for k in state if not k.startswith(prefix)]
        stray = [k for k in others if not _matches(k, _CLIP_TEXT_KEYS)]
        if stray:
            raise _key_error(where, unexpected=stray)
        dropped = others
    else:
        visual, dropped = dict(state), []
    if "proj" in visual:  # the image-text projection: not part of the 768-d embedding we return
        del visual["proj"]
        dropped.append(prefix + "proj")
    converted, unknown = _clip_to_timm(visual, where)
    rename = lambda key: _timm_to_clip_name(key, prefix)  # noqa: E731
    if unknown or (anchors := _missing_anchors(converted, rename)):
        hint = " (A ResNet CLIP is not a ViT and is not supported.)" if any("layer1." in k for k in unknown) else ""
        raise _key_error(where, [] if unknown else anchors, [prefix + k for k in unknown], hint)
    arch = _infer_arch(converted, num_heads, where, act="quick_gelu", eps=1e-5)
    model = _build(converted, arch, (CLIP_MEAN, CLIP_STD), where, image_size, rename=rename)
    model.load_report = LoadReport(str(path), "clip", tuple(sorted(dropped, key=_natural)), model.arch,
                                   arch["image_size"], ignored)
    return model


# ---------------------------------------------------------------------------------------------
# transformers ViT folders (the mapping is in hf.py).
# ---------------------------------------------------------------------------------------------
def _load_hf(path: Path, image_size: int | None, num_heads: int | None) -> VisionTransformer:
    where = f"{path} (format 'hf')"
    state, arch, normalisation, dropped, unknown, rename = read_hf(path, num_heads)
    if unknown:
        raise _key_error(where, unexpected=unknown)
    model = _build(state, arch, normalisation, where, image_size, rename=rename)
    model.load_report = LoadReport(str(path), "hf", tuple(sorted(dropped, key=_natural)), model.arch,
                                   arch["image_size"])
    return model


# ---------------------------------------------------------------------------------------------
# The native format (written and read in :mod:`.native`).
# ---------------------------------------------------------------------------------------------
def _load_native(path: Path, image_size: int | None, num_heads: int | None) -> VisionTransformer:
    if num_heads is not None:
        raise ValueError("num_heads cannot be overridden for a native encoder: its encoder.json fixes it")
    weights, _ = _native_paths(path)
    meta = read_native_metadata(path)
    where = f"{weights} (format 'native')"
    state, _ = _unwrap(read_checkpoint(weights), weights, "native", wrapped=False)
    norm = meta["normalisation"]
    model = _build(state, meta["arch"], (norm["mean"], norm["std"]), where, image_size)
    model.pool = meta["pool"]
    model.load_report = LoadReport(str(path), "native", (), model.arch, meta["arch"]["image_size"])
    return model


# ---------------------------------------------------------------------------------------------
# The entry point.
# ---------------------------------------------------------------------------------------------
def load_encoder(
    path: str | os.PathLike,
    format: str,
    image_size: int | None = None,
    num_heads: int | None = None,
) -> VisionTransformer:
    """Load a checkpoint of ``format`` (one of :data:`FORMATS`) as a :class:`VisionTransformer`.

    The module maps an already-normalised float batch ``(B, 3, H, W)`` to ``(B, D)``; normalise
    a ``[0, 1]`` batch with ``model.normalise(batch01)`` (its ``mean``/``std`` are the weights'
    own: ImageNet for the timm family, CLIP's for clip, the metadata's for native).
    ``image_size``: interpolate the position embeddings for that (square) size now, instead of
    the size the file was made for. ``num_heads``: override the ``width / 64`` default.
    """
    if format not in FORMATS:
        raise ValueError(f"unknown checkpoint format {format!r}; choose one of {', '.join(FORMATS)}")
    path = Path(path)
    if format == "native":
        return _load_native(path, image_size, num_heads)
    if format == "clip":
        return _load_clip(path, image_size, num_heads)
    if format == "hf":
        return _load_hf(path, image_size, num_heads)
    return _load_timm_family(path, format, image_size, num_heads)
