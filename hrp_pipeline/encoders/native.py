"""The project's own encoder format: ``encoder.safetensors`` + ``encoder.json`` (arch, normalisation, pool).

:func:`save_native` writes it (atomically, the metadata last); :func:`read_native_metadata`
validates the JSON; :func:`hrp_pipeline.encoders.checkpoints.load_encoder` with format ``native``
loads it. docs/data.md describes the files.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path

import safetensors.torch

from hrp_pipeline.atomic import replace_atomically
from hrp_pipeline.checkpoint_files import CheckpointError
from hrp_pipeline.encoders.vit import POOLS, VisionTransformer

__all__ = ["NATIVE_FORMAT", "NATIVE_VERSION", "read_native_metadata", "save_native"]

NATIVE_FORMAT = "hrp-native"
NATIVE_VERSION = 1
NATIVE_WEIGHTS = "encoder.safetensors"
NATIVE_METADATA = "encoder.json"
#: The ``arch`` entries of ``encoder.json``: exactly :attr:`VisionTransformer.arch`'s keys.
NATIVE_ARCH_KEYS = (
    "embed_dim", "depth", "num_heads", "patch_size", "image_size", "mlp_ratio", "qkv_bias",
    "patch_bias", "pre_norm", "act", "eps",
)

#: Keys that must be present before the architecture can be read from the tensors.


def _native_paths(path: str | os.PathLike) -> tuple[Path, Path]:
    path = Path(path)
    if path.is_dir():
        return path / NATIVE_WEIGHTS, path / NATIVE_METADATA
    if path.suffix == ".safetensors":
        return path, path.with_suffix(".json")
    raise CheckpointError(f"{path}: a native encoder is a directory or a .safetensors file (with its .json beside it)")


def _check_normalisation(normalisation: object, where: str) -> dict[str, list[float]]:
    if not isinstance(normalisation, Mapping) or set(normalisation) != {"mean", "std"}:
        raise CheckpointError(
            f"{where}: normalisation must be {{'mean': [3 numbers], 'std': [3 numbers]}}, got {normalisation!r}"
        )
    out = {}
    for name in ("mean", "std"):
        values = normalisation[name]
        if (not isinstance(values, (list, tuple)) or len(values) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)):
            raise CheckpointError(f"{where}: normalisation {name!r} must be 3 numbers, got {values!r}")
        out[name] = [float(v) for v in values]
    if min(out["std"]) <= 0:
        raise CheckpointError(f"{where}: normalisation std must be positive, got {out['std']}")
    return out


def read_native_metadata(path: str | os.PathLike) -> dict:
    """The validated ``encoder.json`` of a native encoder (directory or ``.safetensors`` path)."""
    _, meta_path = _native_paths(path)
    if not meta_path.is_file():
        raise FileNotFoundError(f"native encoder metadata {meta_path} does not exist")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{meta_path} is not valid JSON: {error}") from error
    where = str(meta_path)
    if not isinstance(meta, dict) or meta.get("format") != NATIVE_FORMAT:
        raise CheckpointError(f"{where}: not an {NATIVE_FORMAT!r} metadata file")
    if meta.get("version") != NATIVE_VERSION:
        raise CheckpointError(
            f"{where}: native format version {meta.get('version')!r}; this hrp-pipeline reads version {NATIVE_VERSION}"
        )
    arch = meta.get("arch")
    if not isinstance(arch, dict) or set(arch) != set(NATIVE_ARCH_KEYS):
        found = sorted(arch) if isinstance(arch, dict) else arch
        raise CheckpointError(f"{where}: 'arch' must have exactly the keys {list(NATIVE_ARCH_KEYS)}, got {found}")
    meta["normalisation"] = _check_normalisation(meta.get("normalisation"), where)
    meta["pool"] = meta.get("pool", "cls")
    if meta["pool"] not in POOLS:
        raise CheckpointError(f"{where}: 'pool' must be one of {', '.join(POOLS)}, got {meta['pool']!r}")
    if not isinstance(meta.get("source", {}), dict):
        raise CheckpointError(f"{where}: 'source' must be a JSON object")
    return meta


def save_native(
    model: VisionTransformer,
    directory: str | os.PathLike,
    normalisation: Mapping[str, list[float]] | None = None,
    source: Mapping | None = None,
) -> Path:
    """Write ``model`` as a native encoder: ``directory/encoder.safetensors`` + ``encoder.json``.

    ``normalisation`` defaults to the model's own ``mean``/``std``; ``source`` is free-form
    JSON (where the weights came from: format, file, stage, ...). Tensors are saved as they
    are (dtype included). Each file is written atomically, the metadata last, so a killed
    write never leaves a weights file that looks complete. Returns ``directory``.
    """
    if not isinstance(model, VisionTransformer):
        raise TypeError(f"save_native writes a VisionTransformer, got {type(model).__name__}")
    directory = Path(directory)
    norm = _check_normalisation(
        {k: list(v) for k, v in (normalisation or model.normalisation).items()}, "normalisation"
    )
    meta = {"format": NATIVE_FORMAT, "version": NATIVE_VERSION, "arch": model.arch,
            "normalisation": norm, "source": dict(source or {})}
    if model.pool != "cls":  # how the embedding is read (vit.POOLS); files without it read the CLS token
        meta["pool"] = model.pool
    try:
        text = json.dumps(meta, indent=2) + "\n"
    except TypeError as error:
        raise ValueError(f"source must be JSON-serialisable: {error}") from error
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in model.state_dict().items()}
    directory.mkdir(parents=True, exist_ok=True)
    replace_atomically(directory / NATIVE_WEIGHTS, lambda tmp: safetensors.torch.save_file(tensors, tmp))
    replace_atomically(directory / NATIVE_METADATA, lambda tmp: tmp.write_text(text))
    return directory
