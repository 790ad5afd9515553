"""Params at the stage boundary: ``params.yaml`` into one checked tree of frozen dataclasses.

Library code never opens ``params.yaml``. A stage reads it once, in one call (:meth:`Params.load`):
unknown top-level keys are refused, the keys more than one stage reads are typed and checked
(:class:`TopLevel`, each defined once here), and the stage takes its part of the tree with its
section's ``from_params(params)`` (:meth:`Params.part`), which rejects unknown keys so that a typo
fails loudly instead of silently running the default. Sections are built when a stage takes them,
so that a stage imports (and its dvc.yaml deps list) only its own config modules. A section is a
:func:`section` dataclass whose fields declare their own constraints (``steps: Annotated[int,
at_least(1)] = 2000``), checked whenever one is built; its ``__post_init__`` keeps only the checks
that relate two fields.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import numbers
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A params.yaml value is missing, unknown or invalid."""


#: The paper's loss weights (its section 3), the defaults of lambda_ct, lambda_hand, lambda_obj.
PAPER_LAMBDAS = {"lambda_ct": 0.005, "lambda_hand": 0.5, "lambda_obj": 0.05}
#: Which weights HRP fine-tunes (top-level ``finetune_scheme``).
FINETUNE_SCHEMES = ("layernorm", "all")
#: The stage sections of params.yaml, one per stage or group of stages.
SECTIONS = ("ingest", "detect", "extract", "encoder", "pretrain", "sim", "probe", "policy")
#: The top-level keys every compute stage reads besides its own (report reads none of them).
RUN_PARAMS = ("threads",)


@dataclasses.dataclass(frozen=True)
class Check:
    """A constraint declared on one field of a params section: ``Annotated[int, at_least(1)]``."""

    holds: Callable[[Any], bool]
    expected: str  # what the message says the value must be, e.g. "must be >= 1"

    def __call__(self, name: str, value: Any) -> None:
        if not self.holds(value):
            raise ValueError(f"{name} {self.expected}, got {value!r}")


def at_least(low: float) -> Check:
    return Check(lambda v: v >= low, f"must be >= {low}")


def within(low: float, high: float, low_open: bool = True, high_open: bool = False) -> Check:
    """``low < v <= high`` by default; the brackets of the message say which ends are open."""
    def holds(v) -> bool:
        return (low < v if low_open else low <= v) and (v < high if high_open else v <= high)
    return Check(holds, f"must be in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}")


def one_of(choices: Sequence[str]) -> Check:
    return Check(lambda v: v in choices, f"must be one of {', '.join(choices)}")


def all_of(choices: Sequence[str]) -> Check:
    """A non-empty list of distinct names from ``choices``."""
    return Check(lambda v: bool(v) and len(set(v)) == len(v) and all(x in choices for x in v),
                 f"must be a non-empty list of distinct names of {', '.join(choices)}")


#: A number above zero (a learning rate, a rate).
POSITIVE = Check(lambda v: v > 0, "must be positive")
#: A finite number above zero (a threshold in pixels, a frame rate).
FINITE_POSITIVE = Check(lambda v: math.isfinite(v) and v > 0, "must be a finite number > 0")
#: A finite number >= 0 (a scale where 0 turns something off).
FINITE_AT_LEAST_0 = Check(lambda v: math.isfinite(v) and v >= 0, "must be a finite number >= 0")
#: A probability or a share: a number in [0, 1].
SHARE = within(0, 1, low_open=False)
#: A text that must not be empty (a file the stage needs).
NOT_EMPTY = Check(bool, "must not be empty")
#: A precision switch (hrp_pipeline.precision): true, false or auto.
TRUE_FALSE_AUTO = Check(lambda v: isinstance(v, bool) or v == "auto", "must be true, false or auto")


def sides_at_least(low: int) -> Check:
    """A (height, width) pair of image sides, each at least ``low`` pixels."""
    return Check(lambda v: len(v) == 2 and all(s >= low for s in v), f"must be (height, width) with sides >= {low}")


#: The type check of a field whose annotation is a plain scalar, for sections built in code (from
#: params.yaml, :func:`from_mapping` has converted the value already): numpy scalars pass, bools
#: are not numbers.
_TYPE_CHECKS = {
    int: Check(lambda v: isinstance(v, numbers.Integral) and not isinstance(v, bool), "must be an integer"),
    float: Check(lambda v: isinstance(v, numbers.Real) and not isinstance(v, bool), "must be a number"),
    str: Check(lambda v: isinstance(v, str), "must be a string"),
    bool: Check(lambda v: isinstance(v, bool), "must be true or false"),
}


@functools.cache
def _field_checks(cls: type) -> tuple[tuple[str, tuple[Check, ...]], ...]:
    hints = typing.get_type_hints(cls, include_extras=True)
    out = []
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        base = typing.get_args(hint)[0] if typing.get_origin(hint) is typing.Annotated else hint
        declared = tuple(m for m in getattr(hint, "__metadata__", ()) if isinstance(m, Check))
        out.append((f.name, ((_TYPE_CHECKS[base],) if base in _TYPE_CHECKS else ()) + declared))
    return tuple(out)


def section(cls: type[T]) -> type[T]:
    """``@dataclass(frozen=True)`` for a params section: every field's declared :class:`Check` runs
    when one is built (from params.yaml or in code), then the class's own ``__post_init__``."""
    own = cls.__dict__.get("__post_init__")

    def __post_init__(self) -> None:
        for name, checks in _field_checks(type(self)):
            for check in checks:
                check(name, getattr(self, name))
        if own is not None:
            own(self)

    cls.__post_init__ = __post_init__
    return dataclasses.dataclass(frozen=True)(cls)


#: The type of ``future_offset`` wherever a config holds it (the label horizon, frames).
FutureOffset = Annotated[int, at_least(1)]


def _threads_ok(value: Any) -> bool:
    return value == "auto" or (isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= 1)


#: The top-level ``threads`` (hrp_pipeline.threads): auto or a number of threads per process.
THREADS = Check(_threads_ok, "must be auto or a positive integer")


@section
class TopLevel:
    """The params.yaml keys more than one stage reads, each defined once here (its type, default
    and check). A section may not set them: they cannot differ between the stages that read them."""

    #: The label horizon k (frames): the hand label of frame t is the wrist at t + k; ingest drops
    #: clips with at most k frames, extract labels with it.
    future_offset: FutureOffset = 30
    threads: Annotated[int | str, THREADS] = "auto"  # threads per process (hrp_pipeline.threads)
    #: One policy per (encoder, task, seed), each evaluated on its own starts.
    seeds: Annotated[tuple[int, ...], Check(lambda v: bool(v) and len(set(v)) == len(v) and min(v) >= 0,
                                            "must be a non-empty list of distinct non-negative integers")] = (0,)
    lambda_ct: Annotated[float, at_least(0)] = PAPER_LAMBDAS["lambda_ct"]  # HRP loss weights (paper: section 3)
    lambda_hand: Annotated[float, at_least(0)] = PAPER_LAMBDAS["lambda_hand"]
    lambda_obj: Annotated[float, at_least(0)] = PAPER_LAMBDAS["lambda_obj"]
    finetune_scheme: Annotated[str, one_of(FINETUNE_SCHEMES)] = "layernorm"  # which weights HRP fine-tunes


#: Every top-level key of params.yaml: the shared keys, then the stage sections.
TOP_LEVEL = tuple(f.name for f in dataclasses.fields(TopLevel)) + SECTIONS
#: The label horizon's default (TopLevel.future_offset).
FUTURE_OFFSET = TopLevel.future_offset


@dataclasses.dataclass(frozen=True)
class Params:
    """params.yaml read and checked in one call (:meth:`load`): the shared keys built (``top``), the
    stage sections kept as given until a stage takes its part (``XConfig.from_params(params)``)."""

    top: TopLevel = dataclasses.field(default_factory=TopLevel)
    sections: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path) -> Params:
        """The params file at ``path`` (every error a :class:`ConfigError` that names the file)."""
        return cls.of(load_params(path), where=str(path))

    @classmethod
    def of(cls, mapping: Mapping[str, Any], where: str = "params") -> Params:
        """The tree of a params mapping (as params.yaml holds it)."""
        mapping = as_mapping(mapping, where)
        message = unknown_keys(mapping, TOP_LEVEL, "top-level")
        if message:
            raise ConfigError(f"{where}: {message}")
        try:
            top = from_mapping(TopLevel, {k: v for k, v in mapping.items() if k not in SECTIONS}, "")
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}") from err
        return cls(top, {k: v for k, v in mapping.items() if k in SECTIONS})

    def part(self, name: str, *shared: str) -> dict[str, Any]:
        """Section ``name`` as a mapping, with the shared keys ``shared`` filled in from the top level
        (the section itself may not set them)."""
        out = dict(as_mapping(self.sections.get(name), name))
        for key in shared:
            if key in out:
                raise ConfigError(f"{name}.{key}: {key} is a top-level key (more than one stage reads it); set it there")
            out[key] = getattr(self.top, key)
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


def as_mapping(value: Any, where: str) -> Mapping[str, Any]:
    """A params section as a mapping (None: empty); anything else is refused."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where} must be a mapping of keys to values, got {value!r}")
    return value


def load_params(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"params file {path} does not exist")
    if not path.is_file():
        raise ConfigError(f"params file {path} is not a file")
    try:
        params = yaml.safe_load(path.read_text()) or {}
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path} is not a text file (YAML): {err.reason} at byte {err.start}") from err
    except yaml.YAMLError as err:
        where = getattr(err, "problem_mark", None)
        at = f" at line {where.line + 1}, column {where.column + 1}" if where is not None else ""
        raise ConfigError(f"{path} is not valid YAML{at}: {getattr(err, 'problem', None) or err}") from err
    if not isinstance(params, dict):
        raise ConfigError(f"{path} must hold a mapping at the top level")
    return params


def _convert(value: Any, annotation: Any, where: str) -> Any:
    origin = typing.get_origin(annotation)
    if dataclasses.is_dataclass(annotation):  # a sub-section: a mapping (empty or None: its defaults)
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
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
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
    mapping = dict(as_mapping(mapping, where))
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    message = unknown_keys(mapping, list(fields), where or "top-level")
    if message:
        raise ConfigError(message)
    kwargs = {name: _convert(value, hints[name], f"{where}.{name}" if where else name) for name, value in mapping.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where}: {err}" if where else str(err)) from err
