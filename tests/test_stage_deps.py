"""dvc.yaml's code deps cover every project file each stage imports (scripts/stage_deps.py)."""

from __future__ import annotations

import ast
import pytest
import yaml

from hrp_pipeline import imports
from hrp_pipeline.hashing import code_fingerprint
from tests.helpers import REPO as ROOT
from tests.helpers import load_script

stage_deps = load_script("stage_deps")

STAGES = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def test_every_stage_lists_what_it_imports():
    missing = stage_deps.missing_deps()
    assert not missing, "dvc.yaml deps miss imported files (run `python scripts/stage_deps.py`): " + str(missing)


def test_every_command_stage_is_checked():
    modules = {name: stage_deps.stage_module(stage["cmd"]) for name, stage in STAGES.items()}
    assert all(modules.values()), modules
    assert all((ROOT / m).is_file() for m in modules.values())


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_a_removed_dep_is_named(stage, tmp_path):
    """Drop one code dep the stage's imports need: the check names the stage and the file."""
    config = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    deps = config["stages"][stage]["deps"]
    closure = imports.import_closure(stage_deps.stage_module(config["stages"][stage]["cmd"]))
    # the stage's own command module is always imported, and always a file dep
    own = stage_deps.stage_module(config["stages"][stage]["cmd"])
    assert own in deps and own in closure
    deps.remove(own)
    (tmp_path / "dvc.yaml").write_text(yaml.safe_dump(config))
    assert stage_deps.missing_deps(tmp_path / "dvc.yaml") == {stage: [own]}


def test_follows_imports_inside_functions_relative_imports_and_package_inits(tmp_path):
    (tmp_path / "stages").mkdir()
    pkg = tmp_path / "hrp_pipeline" / "sub"
    pkg.mkdir(parents=True)
    (tmp_path / "stages" / "__init__.py").write_text("")
    (tmp_path / "stages" / "go.py").write_text("def main():\n    from hrp_pipeline.sub import a\n")
    (tmp_path / "hrp_pipeline" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .b import thing\nimport numpy\n")
    (pkg / "b.py").write_text("from hrp_pipeline import c\nthing = 1\n")
    (tmp_path / "hrp_pipeline" / "c.py").write_text("")
    (tmp_path / "hrp_pipeline" / "unused.py").write_text("")
    assert imports.import_closure("stages/go.py", tmp_path) == {
        "stages/go.py", "hrp_pipeline/__init__.py", "hrp_pipeline/sub/__init__.py", "hrp_pipeline/sub/a.py",
        "hrp_pipeline/sub/b.py", "hrp_pipeline/c.py",
    }
    (tmp_path / "dvc.yaml").write_text(yaml.safe_dump({"stages": {"go": {
        "cmd": "hrp-pipeline go", "deps": ["data/in", "stages", "hrp_pipeline/sub", "hrp_pipeline/__init__.py"]}}}))
    assert stage_deps.missing_deps(tmp_path / "dvc.yaml", tmp_path) == {"go": ["hrp_pipeline/c.py"]}


def test_code_fingerprint_changes_with_the_modules_imported_and_only_those(tmp_path):
    """The caches' code key (rollouts, embeddings) follows the import closure: an edit to a module
    the computation imports, lazily too, is a new key; one elsewhere in the package keeps it."""
    pkg = tmp_path / "hrp_pipeline"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "run.py").write_text("def go():\n    from hrp_pipeline.used import f\n")
    (pkg / "used.py").write_text("f = 1\n")
    (pkg / "elsewhere.py").write_text("g = 1\n")
    before = code_fingerprint("hrp_pipeline.run", root=tmp_path)
    (pkg / "elsewhere.py").write_text("g = 2  # an edit the rollouts never run\n")
    code_fingerprint.cache_clear()  # once per process (whose imported code cannot change)
    assert code_fingerprint("hrp_pipeline.run", root=tmp_path) == before
    (pkg / "used.py").write_text("f = 2  # an edit they do\n")
    code_fingerprint.cache_clear()
    after = code_fingerprint("hrp_pipeline.run", root=tmp_path)
    assert after != before
    # The libraries named are in the key too (a detector names its own: tests/detect/test_stage.py).
    assert code_fingerprint("hrp_pipeline.run", ("numpy",), root=tmp_path) not in (after, before)
    with pytest.raises(ValueError, match="not a module file"):
        code_fingerprint("hrp_pipeline", root=tmp_path)


def test_no_module_is_imported_by_a_string():
    """The closure sees import statements only; the project imports nothing by name at run time."""
    hits = [p.relative_to(ROOT).as_posix() for d in ("hrp_pipeline", "stages") for p in (ROOT / d).rglob("*.py")
            if any(word in p.read_text() for word in ("import_module(", "__import__("))]
    assert hits == []


def _import_graph():
    files = [p.relative_to(ROOT).as_posix() for d in ("hrp_pipeline", "stages") for p in (ROOT / d).rglob("*.py")]
    return {f: {t for m in imports.imported_modules(ROOT / f) for t in imports.module_files(m)[-1:]
                if t != f and not t.endswith("__init__.py")} for f in files}


def _cycles(graph):
    """Strongly connected components of more than one file (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_no_import_circle_and_the_library_never_imports_the_commands():
    graph = _import_graph()  # every import, inside functions and under TYPE_CHECKING too
    assert _cycles(graph) == []
    assert _cycles({"a.py": {"b.py"}, "b.py": {"c.py"}, "c.py": {"a.py"}}) == [["a.py", "b.py", "c.py"]]
    assert not [f for f, targets in graph.items() if f.startswith("hrp_pipeline/")
                and any(t.startswith("stages/") for t in targets)]


def test_no_library_module_is_much_over_400_lines():
    sizes = {p.relative_to(ROOT).as_posix(): len(p.read_text().splitlines()) for p in (ROOT / "hrp_pipeline").rglob("*.py")}
    assert {f: n for f, n in sizes.items() if n > 430} == {}


def test_no_two_public_classes_share_a_name():
    """A name means one thing: two ``CheckpointError`` classes made a caller catch one and miss
    the other (private helper classes, ``_Worker``, may repeat per module)."""
    where: dict[str, list[str]] = {}
    for path in sorted((ROOT / "hrp_pipeline").rglob("*.py")):
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                where.setdefault(node.name, []).append(path.relative_to(ROOT).as_posix())
    assert {name: files for name, files in where.items() if len(files) > 1} == {}
