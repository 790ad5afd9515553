"""Every ```python snippet of docs/data.md and the README runs, as written, in a tiny project's root.

Each snippet runs on its own (a fresh namespace), with the working directory at the project root
as the docs assume. A failure is reported at the file and line of the docs (the test id names
where the snippet starts; its traceback's lines are the docs' own).
"""

from __future__ import annotations

import re

import pytest

from tests.conftest import REPO

SNIPPET = re.compile(r"^```python\n(.*?)^```", re.DOTALL | re.MULTILINE)
DOCS = [REPO / "docs" / "data.md", REPO / "README.md"]


def snippets() -> list:
    found = []
    for doc in DOCS:
        text = doc.read_text()
        for match in SNIPPET.finditer(text):
            line = text.count("\n", 0, match.start()) + 1
            name = str(doc.relative_to(REPO))
            # Padded with blank lines, so that a traceback's line numbers are those of the docs.
            found.append(pytest.param(name, "\n" * line + match.group(1), id=f"{name}:{line}"))
    return found


def test_the_docs_have_snippets():
    assert len([p for p in snippets() if p.values[0].startswith("docs/data.md")]) >= 10


@pytest.mark.slow
@pytest.mark.parametrize(("doc", "code"), snippets())
def test_snippet_runs(doc, code, tiny_project, monkeypatch):
    monkeypatch.chdir(tiny_project)
    exec(compile(code, doc, "exec"), {"__name__": "snippet"})  # noqa: S102 - running the docs is the test
