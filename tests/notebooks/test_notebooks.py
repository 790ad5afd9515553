"""notebooks/: stored without outputs, and each one runs top to bottom on a tiny project.

The kernel is the ``python3`` kernel of this venv's ipykernel (jupyter_client starts it with
this interpreter), started in the project's ``notebooks/`` folder with no ``HRP_ROOT``, as a
user's ``jupyter lab notebooks/`` would: each notebook's first cell finds the project from there.
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from tests.conftest import REPO

NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
EXPECTED = {"01_clips_and_detections.ipynb", "02_labels.ipynb", "03_experiments.ipynb"}


def execute(nb: nbformat.NotebookNode, cwd: Path) -> nbformat.NotebookNode:
    """Run every cell in a fresh kernel started in ``cwd``; a failing cell raises with its traceback."""
    NotebookClient(nb, kernel_name="python3", timeout=300, resources={"metadata": {"path": str(cwd)}}).execute()
    return nb


def text(cell) -> str:
    return "".join(o.get("text", "") for o in cell.outputs if o.output_type == "stream")


def test_the_notebooks_are_there():
    assert {p.name for p in NOTEBOOKS} == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata.kernelspec.name == "python3"
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, (
                f"{path.name}, cell {i} has stored outputs: clear them before committing "
                f"(`jupyter nbconvert --clear-output --inplace notebooks/*.ipynb`)")


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_runs_top_to_bottom_after_make_run(path, tiny_project, monkeypatch):
    monkeypatch.delenv("HRP_ROOT", raising=False)
    start = tiny_project / "notebooks"
    start.mkdir(exist_ok=True)
    nb = execute(nbformat.read(path, as_version=4), start)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert text(code[0]).strip() == f"project: {tiny_project.resolve()}"
    figures = sum("image/png" in o.get("data", {}) for c in code for o in c.outputs)
    assert figures >= 3, f"{path.name} drew {figures} figures"
    errors = [o for c in code for o in c.outputs if o.output_type == "error"]
    assert not errors


@pytest.mark.slow
def test_the_kernel_is_this_venv_and_hrp_root_wins(tiny_project, tmp_path, monkeypatch):
    """From a folder outside any project, ``HRP_ROOT`` names it; without it the first cell says what to do."""
    monkeypatch.setenv("HRP_ROOT", str(tiny_project))
    first = next(c for c in nbformat.read(NOTEBOOKS[0], as_version=4).cells if c.cell_type == "code")
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_code_cell("import sys\nprint(sys.prefix)"),
        first,
        nbformat.v4.new_code_cell(f"del os.environ['HRP_ROOT']\nos.chdir({str(tmp_path)!r})\n"
                                  "try:\n    project_root()\nexcept FileNotFoundError as e:\n    print(e)"),
    ]
    execute(nb, tmp_path)
    assert text(nb.cells[0]).strip() == sys.prefix
    assert text(nb.cells[1]).strip() == f"project: {tiny_project.resolve()}"
    assert "no dvc.yaml in" in text(nb.cells[2]) and "set HRP_ROOT" in text(nb.cells[2])
