"""Content hashes of input files, for cache keys and run keys; the code and folder fingerprints
that the rollout and embedding caches key their entries by."""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path

from hrp_pipeline.imports import ROOT, import_closure, module_files


@functools.lru_cache(maxsize=1024)
def _sha256(path: str, size: int, mtime_ns: int) -> str:
    # Keyed by size and mtime too, so a rewritten file is hashed again, and a file read for many
    # clips (an EPIC pickle serves every clip of its video) is hashed once per run.
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def json_sha256(value: object) -> str:
    """sha256 of ``value`` as JSON with sorted keys (anything JSON cannot write, as ``str``): the
    key of a cache entry or a run, equal exactly when the payloads are."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()


def file_sha256(path: str | Path) -> str:
    stat = Path(path).stat()
    return _sha256(str(path), stat.st_size, stat.st_mtime_ns)


#: The libraries whose versions can change a rollout or an embedding: stepping, rendering, the
#: networks (:func:`code_fingerprint`'s default; a detector names its own).
LIBRARIES = ("mujoco", "metaworld", "gymnasium", "torch", "numpy")


def _files_digest(paths: list[Path], root: Path) -> str:
    """One hash of ``paths``: each one's name under ``root`` and content hash
    (:func:`file_sha256`, which hashes a file again only once it changed)."""
    digest = hashlib.sha256()
    for path in sorted(paths):
        digest.update(f"{path.relative_to(root)}:{file_sha256(path)}\n".encode())
    return digest.hexdigest()


@functools.lru_cache(maxsize=None)
def code_fingerprint(module: str, libraries: tuple[str, ...] = LIBRARIES, *, root: Path = ROOT) -> str:
    """What an outcome computed by ``module`` (a dotted name, e.g. ``__name__``) depends on
    besides its inputs: the source of every project file importing it runs
    (:func:`hrp_pipeline.imports.import_closure`, the measure dvc.yaml's deps are checked by, so
    an edit elsewhere, e.g. to the labels or the report, keeps the entries), the versions of
    ``libraries`` (distribution names) and, when torch is one of them, the CPU path torch takes
    (kernels differ in rounding; torch is imported only then). Computed once per process and
    arguments (the code a process has imported does not change)."""
    from importlib.metadata import version

    path = module.replace(".", "/") + ".py"
    if path not in module_files(module, root):
        raise ValueError(f"code_fingerprint: {module!r} is not a module file of the project")
    sources = [root / f for f in import_closure(path, root)]
    payload = {"source": _files_digest(sources, root), "libraries": {name: version(name) for name in libraries}}
    if "torch" in libraries:
        import torch

        payload["cpu"] = torch.backends.cpu.get_cpu_capability()
    return json_sha256(payload)


def folder_fingerprint(folder: str) -> str:
    """The content hash of every file under ``folder`` (a policy, an encoder)."""
    root = Path(folder)
    return _files_digest([p for p in root.rglob("*") if p.is_file()], root)
