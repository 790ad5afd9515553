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

import sys
from pathlib import Path

import yaml

from hrp_pipeline.imports import ROOT, import_closure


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
