"""Loading the public 100DOH checkpoint (``faster_rcnn_1_8_132028.pth``) into ``HandObjectNet``.

The public file is a ``torch.save`` dict: ``model`` (the state dict of ``resnet(pascal_classes,
101)``), ``pooling_mode`` (``'align'`` or ``'pool'``) and training leftovers (``epoch``,
``optimizer``, ``session``, ...), which are ignored. It is read with
``torch.load(weights_only=True)``: no arbitrary unpickling. When ``pooling_mode`` is absent the
demo keeps ``cfg.POOLING_MODE`` from ``cfgs/res101.yml``, i.e. ``'align'``; so does this loader.

Key check: the ``model`` keys must be exactly :class:`HandObjectNet`'s, with the same shapes.
BatchNorm ``num_batches_tracked`` buffers (written by PyTorch >= 0.4.1, absent from older
files) are accepted present or absent: they only count training steps and have no effect in
eval mode; absent ones keep the module's value (0). Any other missing or unexpected key, or a
shape mismatch, raises :class:`CheckpointError` naming the first few with counts.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import torch

from hrp_pipeline.checkpoint_files import CheckpointError
from hrp_pipeline.detect.doh_net.model import POOLING_MODES, HandObjectNet
from hrp_pipeline.hashing import file_sha256

PUBLIC_FILE = "faster_rcnn_1_8_132028.pth"
_OPTIONAL_SUFFIX = ".num_batches_tracked"
_SHOW = 5


def where_to_get(path: Path) -> str:
    return (
        f"100DOH checkpoint not found at {path}. Download {PUBLIC_FILE} (the 'handobj_100K+ego' model, "
        "stored by the demo as models/res101_handobj_100K/pascal_voc/) from the link in the README of "
        "https://github.com/ddshan/hand_object_detector and put it at the path given by the param "
        "detect.doh.checkpoint."
    )


def checkpoint_sha256(path: str | Path) -> str:
    """Hex SHA-256 of the file's bytes (to record which weights produced a run)."""
    return file_sha256(path)


def _listing(keys: list[str]) -> str:
    shown = ", ".join(keys[:_SHOW])
    more = f", ... ({len(keys) - _SHOW} more)" if len(keys) > _SHOW else ""
    return f"{len(keys)}: {shown}{more}"


def check_state_dict(state: dict[str, torch.Tensor], expected: dict[str, torch.Tensor]) -> None:
    """Raise :class:`CheckpointError` unless ``state`` has exactly ``expected``'s keys (optional
    ``num_batches_tracked`` aside) and shapes."""
    bad_type = sorted(k for k, v in state.items() if not isinstance(v, torch.Tensor))
    missing = sorted(k for k in expected if k not in state and not k.endswith(_OPTIONAL_SUFFIX))
    unexpected = sorted(k for k in state if k not in expected)
    shapes = sorted(
        f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state and isinstance(state[k], torch.Tensor) and tuple(state[k].shape) != tuple(v.shape)
    )
    problems = []
    if missing:
        problems.append(f"missing keys {_listing(missing)}")
    if unexpected:
        problems.append(f"unexpected keys {_listing(unexpected)}")
    if shapes:
        problems.append(f"shape mismatches {_listing(shapes)}")
    if bad_type:
        problems.append(f"non-tensor values {_listing(bad_type)}")
    if problems:
        raise CheckpointError("checkpoint does not match the 100DOH HandObjectNet: " + "; ".join(problems))


def _reason(exc: Exception) -> str:
    """torch's error in one line: the unpickler's own reason where torch wraps it in advice."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    for i, line in enumerate(lines[:-1]):
        if line.endswith("WeightsUnpickler error:"):
            return lines[i + 1]
    return lines[0] if lines else type(exc).__name__


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu", **net_kwargs) -> HandObjectNet:
    """Read the public checkpoint at ``path`` -> an eval-mode :class:`HandObjectNet` on ``device``.

    ``net_kwargs`` go to :class:`HandObjectNet` (proposal counts; defaults are the public ones).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(where_to_get(path))
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"{path} ({path.stat().st_size:,} bytes): torch.load(weights_only=True) cannot read it ({_reason(exc)}): "
            f"either the file is damaged (download it again) or it holds objects beyond plain tensors and strings "
            f"(re-save its 'model' state dict and 'pooling_mode' as such); no arbitrary pickle is executed"
        ) from exc
    except Exception as exc:  # a truncated file, or not a torch file at all (torch raises many kinds)
        raise CheckpointError(f"{path} is not a readable torch checkpoint (damaged or truncated? download it "
                              f"again); torch said: {_reason(exc)}") from exc
    if not isinstance(blob, dict) or "model" not in blob or not isinstance(blob["model"], dict):
        got = sorted(blob) if isinstance(blob, dict) else type(blob).__name__
        raise CheckpointError(f"{path}: expected a dict with a 'model' state dict, got {got}")
    pooling = blob.get("pooling_mode", "align")
    if pooling not in POOLING_MODES:
        raise CheckpointError(f"{path}: pooling_mode must be one of {POOLING_MODES}, got {pooling!r}")
    net = HandObjectNet(pooling_mode=pooling, **net_kwargs)
    state = blob["model"]
    try:
        check_state_dict(state, net.state_dict())
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    net.load_state_dict(state, strict=False)  # the key set was checked above
    return net.to(device).eval()
