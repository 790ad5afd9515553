"""Reading checkpoint files without running code stored in them.

:func:`read_checkpoint` reads ``.safetensors``, weights-only pickles and TorchScript archives (the latter
by hand, :func:`read_torchscript`: the archive's code is never run); anything else is refused.
Design notes (the three kinds of file, how an archive is read): docs/design.md,
section hrp_pipeline/checkpoint_files.py.
"""

from __future__ import annotations

import argparse
import collections
import io
import os
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import safetensors
import safetensors.torch
import torch

__all__ = [
    "CheckpointError", "SAFE_GLOBALS", "ScriptObject", "TorchScriptState", "is_torchscript",
    "read_checkpoint", "read_torchscript",
]

PICKLE_SUFFIXES = (".pth", ".pt", ".bin", ".ckpt")


class CheckpointError(ValueError):
    """A checkpoint file does not have the layout its format promises (keys, shapes, content): the
    project's one error for weights files, raised by the encoder loaders and the 100DOH loader alike."""


def _numpy_safe_globals() -> list:
    scalar = np._core.multiarray.scalar  # numpy 2's name; numpy 1 wrote numpy.core.multiarray
    dtypes = {type(np.dtype(code)) for code in "?bBhHiIlLqQefdgFDG"}
    return [np.dtype, scalar, (scalar, "numpy.core.multiarray.scalar"),
            *sorted(dtypes, key=lambda t: t.__name__)]


#: Added to ``torch.load``'s weights_only allowlist while a pickle is read (nothing else is).
SAFE_GLOBALS: tuple = (argparse.Namespace, *_numpy_safe_globals())


def read_checkpoint(path: str | os.PathLike) -> object:
    """The object stored in a checkpoint file, read without executing code from the file.

    ``.safetensors`` -> a flat ``dict[str, Tensor]``; a TorchScript archive -> a
    :class:`TorchScriptState`; other ``.pth``/``.pt``/``.bin``/``.ckpt`` pickles -> whatever
    ``torch.load(path, map_location="cpu", weights_only=True)`` accepts with
    :data:`SAFE_GLOBALS` allowed (tensors, numbers, strings, containers, Namespaces, numpy
    scalars). Anything else is refused with a :class:`CheckpointError`.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".safetensors":
        try:
            return safetensors.torch.load_file(path, device="cpu")
        except safetensors.SafetensorError as error:
            raise CheckpointError(f"{path} is not a readable safetensors file: {error}") from error
    if suffix not in PICKLE_SUFFIXES:
        raise CheckpointError(
            f"{path}: unknown checkpoint suffix {path.suffix!r}; expected .safetensors or one of "
            f"{', '.join(PICKLE_SUFFIXES)}"
        )
    if is_torchscript(path):
        return read_torchscript(path)
    try:
        with torch.serialization.safe_globals(list(SAFE_GLOBALS)):
            return torch.load(path, map_location="cpu", weights_only=True)
    except (EOFError, KeyError, ValueError, OSError) as error:  # empty, truncated or not a torch file at all
        raise CheckpointError(f"{path} is not a readable torch checkpoint (damaged, truncated or another kind of "
                              f"file: {type(error).__name__} {error}); download it again") from error
    except pickle.UnpicklingError as error:
        text = str(error)
        # torch's message: a long how-to, then "WeightsUnpickler error: <what was refused>".
        reason = text.split("WeightsUnpickler error:")[-1].strip().splitlines()
        reason = reason[0] if reason else type(error).__name__
        raise CheckpointError(
            f"{path} holds objects other than tensors, plain containers, Namespaces and numpy "
            f"scalars, and is refused: it is read with weights_only=True, which never runs code "
            f"stored in a file ({reason}). Re-save just the state dict (torch.save(state_dict, "
            f"...)) from code you trust."
        ) from error
    except RuntimeError as error:
        raise CheckpointError(f"{path} is not a readable PyTorch checkpoint: {error}") from error


# ---------------------------------------------------------------------------------------------
# TorchScript archives.
# ---------------------------------------------------------------------------------------------
def _archive_prefix(archive: zipfile.ZipFile) -> str | None:
    """``"<name>/"`` of the archive's ``<name>/data.pkl`` beside ``<name>/constants.pkl``."""
    names = set(archive.namelist())
    prefixes = [n[: -len("data.pkl")] for n in names if n.endswith("data.pkl") and n.count("/") == 1]
    found = [p for p in prefixes if p + "constants.pkl" in names]
    return found[0] if len(found) == 1 else None


def is_torchscript(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a TorchScript archive (a zip with ``<name>/constants.pkl``)."""
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as archive:
        return _archive_prefix(archive) is not None


class ScriptObject:
    """An object of a scripted class, as data: its qualified name and its attributes.

    Made by the unpickler in place of the archive's class; it has no methods of the archive's
    and nothing is run to make it. ``state`` is what the pickle's BUILD gave (an attribute
    dict for every module without a scripted ``__getstate__``).
    """

    __slots__ = ("state",)
    qualified_name = "__torch__"

    def __setstate__(self, state: object) -> None:
        object.__setattr__(self, "state", state)


class _Identity:
    """``torch.jit._pickle``'s list-type tags: ``build_intlist(x) -> x``, ``restore_type_tag(x, t) -> x``."""

    __slots__ = ()

    def __call__(self, value, *_type):
        return value


@dataclass(frozen=True)
class _StorageType:
    dtype: torch.dtype


@dataclass(frozen=True)
class _Storage:
    untyped: torch.UntypedStorage
    dtype: torch.dtype


_STORAGE_DTYPES = {
    "DoubleStorage": torch.float64, "FloatStorage": torch.float32, "HalfStorage": torch.float16,
    "BFloat16Storage": torch.bfloat16, "LongStorage": torch.int64, "IntStorage": torch.int32,
    "ShortStorage": torch.int16, "CharStorage": torch.int8, "ByteStorage": torch.uint8,
    "BoolStorage": torch.bool,
}
_IDENTITY_GLOBALS = {
    f"torch.jit._pickle.{name}"
    for name in ("build_intlist", "build_tensorlist", "build_doublelist", "build_boollist", "restore_type_tag")
}


class _RebuildTensor:
    """``torch._utils._rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks)``."""

    __slots__ = ()

    def __call__(self, storage, offset, size, stride, requires_grad=False, hooks=None, metadata=None):
        if not isinstance(storage, _Storage) or not isinstance(offset, int):
            raise pickle.UnpicklingError("a tensor is rebuilt from something that is not an archive storage")
        try:
            size, stride = tuple(int(s) for s in size), tuple(int(s) for s in stride)
            return torch.empty(0, dtype=storage.dtype).set_(storage.untyped, offset, size, stride)
        except (TypeError, ValueError, RuntimeError) as error:
            raise pickle.UnpicklingError(f"a tensor view does not fit its storage: {error}") from error


class _ArchiveUnpickler(pickle.Unpickler):
    """Unpickles a TorchScript ``data.pkl``, resolving only the globals docs/design.md lists."""

    def __init__(self, data: bytes, archive: zipfile.ZipFile, prefix: str) -> None:
        super().__init__(io.BytesIO(data))
        self._archive = archive
        self._prefix = prefix
        self._storages: dict[str, _Storage] = {}
        self._classes: dict[str, type] = {}

    def find_class(self, module: str, name: str):
        qualified = f"{module}.{name}"
        if module == "__torch__" or module.startswith("__torch__."):
            if qualified not in self._classes:
                self._classes[qualified] = type(name, (ScriptObject,), {"__slots__": (), "qualified_name": qualified})
            return self._classes[qualified]
        if qualified == "torch._utils._rebuild_tensor_v2":
            return _RebuildTensor()
        if qualified == "collections.OrderedDict":
            return collections.OrderedDict
        if qualified in _IDENTITY_GLOBALS:
            return _Identity()
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageType(_STORAGE_DTYPES[name])
        raise pickle.UnpicklingError(f"global {qualified!r} is not allowed in a TorchScript archive read here")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType) and isinstance(pid[2], str) and isinstance(pid[4], int)):
            raise pickle.UnpicklingError(f"unknown persistent id {pid!r:.80}")
        _, kind, key, _location, numel = pid
        if key not in self._storages:
            try:
                data = self._archive.read(f"{self._prefix}data/{key}")
            except KeyError as error:
                raise pickle.UnpicklingError(f"storage data/{key} is not in the archive") from error
            itemsize = torch.empty(0, dtype=kind.dtype).element_size()
            if len(data) != numel * itemsize:
                raise pickle.UnpicklingError(f"storage data/{key} holds {len(data)} bytes, not {numel} x {itemsize}")
            untyped = torch.UntypedStorage.from_buffer(data, dtype=torch.uint8) if data else torch.UntypedStorage(0)
            self._storages[key] = _Storage(untyped, kind.dtype)
        return self._storages[key]


@dataclass(frozen=True)
class TorchScriptState:
    """What a TorchScript archive holds: every tensor of the module tree, named as in
    ``state_dict()`` (``visual.conv1.weight``), and the non-tensor attributes of the archive's
    own classes (``input_resolution``); torch.nn modules' hyper-parameters (``embed_dim``,
    ``training``, ...) are left out, since the tensors fix them."""

    tensors: dict[str, torch.Tensor]
    attributes: dict[str, object] = field(default_factory=dict)


_BOOKKEEPING = ("training", "_is_full_backward_hook")


def _holds_tensor(value: object) -> bool:
    if isinstance(value, (torch.Tensor, ScriptObject)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_holds_tensor(v) for v in value)
    if isinstance(value, dict):
        return any(_holds_tensor(k) or _holds_tensor(v) for k, v in value.items())
    return False


def _flatten(obj: ScriptObject, where: str) -> TorchScriptState:
    tensors: dict[str, torch.Tensor] = {}
    attributes: dict[str, object] = {}
    on_path: set[int] = set()

    def walk(node: ScriptObject, prefix: str) -> None:
        state = getattr(node, "state", None)
        if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
            raise CheckpointError(
                f"{where}: {prefix.rstrip('.') or 'the root module'} ({node.qualified_name}) is stored "
                f"through a scripted __getstate__, which only running the archive's code could undo; refused"
            )
        if id(node) in on_path:
            raise CheckpointError(f"{where}: the module tree has a cycle at {prefix.rstrip('.')}")
        on_path.add(id(node))
        library = node.qualified_name.startswith("__torch__.torch.")
        for name, value in state.items():
            key = prefix + name
            if isinstance(value, torch.Tensor):
                tensors[key] = value
            elif isinstance(value, ScriptObject):
                walk(value, key + ".")
            elif _holds_tensor(value):
                raise CheckpointError(f"{where}: {key} holds tensors inside a container; only module attributes are read")
            elif value is not None and name not in _BOOKKEEPING and not library:
                attributes[key] = value
        on_path.discard(id(node))

    walk(obj, "")
    return TorchScriptState(tensors, attributes)


def read_torchscript(path: str | os.PathLike) -> TorchScriptState:
    """The tensors and attributes of a TorchScript archive, read without running any of it."""
    path = Path(path)
    where = f"{path} (TorchScript archive)"
    try:
        with zipfile.ZipFile(path) as archive:
            prefix = _archive_prefix(archive)
            if prefix is None:
                raise CheckpointError(f"{where}: no <name>/data.pkl beside <name>/constants.pkl")
            order = archive.read(prefix + "byteorder").decode().strip() if prefix + "byteorder" in archive.namelist() else "little"
            if order != "little":
                raise CheckpointError(f"{where}: a {order}-endian archive; only little-endian ones are read")
            root = _ArchiveUnpickler(archive.read(prefix + "data.pkl"), archive, prefix).load()
    except CheckpointError:
        raise
    except (pickle.UnpicklingError, EOFError, zipfile.BadZipFile, TypeError, ValueError, AttributeError,
            KeyError, IndexError) as error:
        raise CheckpointError(
            f"{where} holds something other than a module of tensors and plain attributes, and is "
            f"refused without running any of it ({error}). Never torch.jit.load a file you do not trust."
        ) from error
    if not isinstance(root, ScriptObject):
        raise CheckpointError(f"{where}: data.pkl holds a {type(root).__name__}, not a scripted module")
    return _flatten(root, where)
