"""Check dvc.yaml's code deps against what each stage's command module imports.

DVC re-runs a stage only when one of its listed deps changed, so a project file the stage
imports but does not list lets ``dvc repro`` reuse a stale output. This follows every import
statement (top level and inside functions, package ``__init__`` files included) from the
stage's command module ``stages/<command>.py`` through the project's own files, and names the
files no dep covers::

    python scripts/stage_deps.py          # prints each stage's uncovered files; exit 1 if any

tests/test_stage_deps.py runs the same check, so the suite fails when a dep is missing.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("hrp_pipeline", "stages")  # the project's own import roots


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
    """The project files (relative paths) that importing ``start`` runs, ``start`` included."""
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


def stage_module(cmd: str) -> str | None:
    """``stages/<command>.py`` for a ``hrp-pipeline <command> ...`` stage command."""
    words = cmd.split()
    if len(words) < 2 or words[0] != "hrp-pipeline":
        return None
    return f"stages/{words[1].replace('-', '_')}.py"


def covered(path: str, deps: list[str]) -> bool:
    return any(path == dep or path.startswith(dep.rstrip("/") + "/") for dep in deps)


def missing_deps(dvc_yaml: Path = ROOT / "dvc.yaml", root: Path = ROOT) -> dict[str, list[str]]:
    """Per stage, the imported project files that none of its deps covers."""
    stages = yaml.safe_load(dvc_yaml.read_text())["stages"]
    missing = {}
    for name, stage in stages.items():
        module = stage_module(stage["cmd"])
        if module is None:
            continue
        deps = [d for d in stage.get("deps", []) if isinstance(d, str)]
        uncovered = sorted(f for f in import_closure(module, root) if not covered(f, deps))
        if uncovered:
            missing[name] = uncovered
    return missing


def main() -> int:
    missing = missing_deps()
    for stage, files in missing.items():
        print(f"{stage}: imports {len(files)} file(s) its dvc.yaml deps do not list:")
        for f in files:
            print(f"  - {f}")
    if not missing:
        print("every stage's deps cover the project files it imports")
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
