"""Params at the stage boundary: ``params.yaml`` sections into frozen, validated dataclasses.

Library code never opens ``params.yaml``; a stage reads it once (:func:`load_params`) and builds
its config with :func:`from_mapping`, which rejects unknown keys so that a typo fails loudly
instead of silently running the default.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A params.yaml value is missing, unknown or invalid."""


# The top-level keys of params.yaml: one section per stage (or group of stages) and the keys more
# than one stage reads. tests/test_cli.py checks this against params.yaml and dvc.yaml.
TOP_LEVEL = (
    "future_offset", "ingest", "detect", "extract", "lambda_ct", "lambda_hand", "lambda_obj", "finetune_scheme",
    "seeds", "encoder", "pretrain", "sim", "probe", "policy", "threads",
)
#: The top-level keys every compute stage reads besides its own (report reads none of them).
RUN_PARAMS = ("threads",)


# Keys more than one stage reads, defined once (their defaults and checks).
#: The label horizon k (frames): the hand label of frame t is the wrist at t + k; ingest drops clips
#: with at most k frames, extract labels with it.
FUTURE_OFFSET = 30
#: The paper's loss weights (its section 3), the defaults of lambda_ct, lambda_hand, lambda_obj.
PAPER_LAMBDAS = {"lambda_ct": 0.005, "lambda_hand": 0.5, "lambda_obj": 0.05}


def check_future_offset(value: int) -> None:
    if value < 1:
        raise ValueError(f"future_offset must be at least 1, got {value}")


def section_with_top_level(params: Mapping[str, Any], section: str, *keys: str) -> dict[str, Any]:
    """params[section] with the top-level ``keys`` filled in, which the section itself may not set
    (a key other stages read lives at the top level only, so that it cannot differ between them)."""
    out = dict(params.get(section) or {})
    for key in keys:
        if key in out:
            raise ConfigError(f"{section}.{key}: {key} is a top-level key (more than one stage reads it); set it there")
        if key in params:
            out[key] = params[key]
    return out


def unknown_keys(keys, known, where: str) -> str | None:
    """The message for keys of a mapping that are not in ``known``, each with its closest known key
    ("unknown top-level key 'lamda_hand' (did you mean 'lambda_hand'?)"); None when all are known."""
    unknown = sorted(set(keys) - set(known))
    if not unknown:
        return None
    parts = []
    for key in unknown:
        close = difflib.get_close_matches(str(key), [str(k) for k in known], n=1, cutoff=0.6)
        parts.append(f"{key!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    noun = "key" if len(unknown) == 1 else "keys"
    return f"unknown {where} {noun} {', '.join(parts)}; known: {', '.join(known)}"


def load_params(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"params file {path} does not exist")
    with path.open() as f:
        params = yaml.safe_load(f) or {}
    if not isinstance(params, dict):
        raise ConfigError(f"{path} must hold a mapping at the top level")
    message = unknown_keys(params, TOP_LEVEL, "top-level")
    if message:
        raise ConfigError(f"{path}: {message}")
    return params


def _convert(value: Any, annotation: Any, where: str) -> Any:
    origin = typing.get_origin(annotation)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where} must be a mapping, got {value!r}")
        return from_mapping(annotation, value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        args = typing.get_args(annotation)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} entries, got {value!r}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in typing.get_args(annotation):
            return None
        inner = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(inner) == 1:
            return _convert(value, inner[0], where)
        # Plain alternatives such as ``bool | str`` (true, false or auto): the value's own type.
        if any(type(value) is a for a in inner):
            return value
        names = " or ".join(getattr(a, "__name__", str(a)) for a in inner)
        raise ConfigError(f"{where} must be of type {names}, got {value!r}")
    if annotation is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if annotation is int and isinstance(value, bool):
        raise ConfigError(f"{where} must be an integer, got {value!r}")
    if annotation in (int, str, bool) and not isinstance(value, annotation):
        raise ConfigError(f"{where} must be of type {annotation.__name__}, got {value!r}")
    return value


def result_fields(config: Any, *run_only: str) -> dict[str, Any]:
    """A config dataclass as a dict without the ``run_only`` fields: those that change how a stage
    runs (worker processes, loaders), not what it writes. Fingerprints, run keys and recorded
    metadata are made from this, so that those fields never change them."""
    return {k: v for k, v in dataclasses.asdict(config).items() if k not in run_only}


def from_mapping(cls: type[T], mapping: Mapping[str, Any] | None, where: str) -> T:
    """Build dataclass ``cls`` from a params mapping; missing keys take the field default."""
    mapping = dict(mapping or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    message = unknown_keys(mapping, list(fields), f"{where}")
    if message:
        raise ConfigError(message)
    kwargs = {name: _convert(value, hints[name], f"{where}.{name}") for name, value in mapping.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where}: {err}") from err
