"""Which project files a module runs when imported: the import closure that both dvc.yaml's code
deps (``scripts/stage_deps.py``) and the caches' code fingerprints
(:func:`hrp_pipeline.hashing.code_fingerprint`) are measured by.

Every ``import`` statement is followed, at the top level and inside functions (a lazy import
runs when its function does), relative imports and package ``__init__`` files included, through
the project's own packages only. A name imported by string (``importlib``) would be missed: the
project has none (tests/test_stage_deps.py checks)."""

from __future__ import annotations

import ast
from pathlib import Path

#: The project's checkout (or the folder the package is installed in).
ROOT = Path(__file__).resolve().parent.parent
#: The project's own import roots; imports of anything else are not followed.
PACKAGES = ("hrp_pipeline", "stages")


def module_files(name: str, root: Path = ROOT) -> list[str]:
    """The files Python runs to import module ``name`` (its packages' ``__init__`` first)."""
    parts = name.split(".")
    if parts[0] not in PACKAGES:
        return []
    files = []
    for depth in range(1, len(parts) + 1):
        base = root.joinpath(*parts[:depth])
        if (base / "__init__.py").is_file():
            files.append((base / "__init__.py").relative_to(root).as_posix())
        elif base.with_suffix(".py").is_file():
            files.append(base.with_suffix(".py").relative_to(root).as_posix())
            break
        else:
            break
    return files


def imported_modules(path: Path, root: Path = ROOT) -> set[str]:
    """Every module an ``import`` or ``from ... import`` in ``path`` names (submodules included)."""
    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    if path.name == "__init__.py":
        package = ".".join(path.relative_to(root).parts[:-1])
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            names.add(base)
            # `from pkg import sub` imports pkg/sub.py when sub is a module.
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def import_closure(start: str, root: Path = ROOT) -> set[str]:
    """The project files (paths relative to ``root``) that importing ``start`` (a path relative to
    ``root``) runs, ``start`` included."""
    seen: set[str] = set()
    todo = [start]
    while todo:
        rel = todo.pop()
        if rel in seen:
            continue
        seen.add(rel)
        for name in imported_modules(root / rel, root):
            todo.extend(f for f in module_files(name, root) if f not in seen)
    return seen
