"""Citations of docs resolve inside the repository: no tracked file names the reference notes kept
outside it (a clone does not have them), every ``docs/reference.md section N`` names a section
that docs/reference.md has, and every ``docs/<name>.md`` a module mentions exists."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO / "docs" / "reference.md"

#: "docs/reference.md section 8", "... sections 7 and 8", "... sections 1, 2 and 6".
CITATION = re.compile(r"docs/reference\.md,?\s+sections?\s+(\d+(?:\s*(?:,|and|&)\s*\d+)*)")
HEADING = re.compile(r"^## (\d+)\.", re.MULTILINE)
DOC_PATH = re.compile(r"docs/([A-Za-z0-9_.-]+?\.md)\b")


def tracked_texts() -> dict[str, str]:
    """Tracked file -> its text, skipping binary files and files missing from the work tree."""
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    texts = {}
    for name in out.decode().split("\0"):
        path = REPO / name
        if not name or not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue
        try:
            texts[name] = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
    return texts


@pytest.fixture(scope="module")
def texts() -> dict[str, str]:
    return tracked_texts()


def cited_sections(text: str) -> list[int]:
    return [int(n) for m in CITATION.finditer(text) for n in re.findall(r"\d+", m.group(1))]


def test_citation_pattern():
    text = "(docs/reference.md section 8) docs/reference.md sections 7 and 8; docs/reference.md sections 1, 2 and 6"
    assert cited_sections(text) == [8, 7, 8, 1, 2, 6]
    assert sorted(map(int, HEADING.findall("## 4. Labels\n### 5. no\n## 12. x\n"))) == [4, 12]


def test_no_file_cites_the_outside_reference(texts):
    needle = "REFERENCE" + ".md"  # spelled apart, so that this file does not name it either
    offenders = [f"{name}:{i}" for name, text in texts.items()
                 for i, line in enumerate(text.splitlines(), 1) if needle in line]
    assert not offenders, f"cite docs/reference.md instead of {needle}: {offenders}"


def test_reference_sections_exist(texts):
    assert REFERENCE.is_file(), "docs/reference.md is missing"
    sections = {int(n) for n in HEADING.findall(REFERENCE.read_text(encoding="utf-8"))}
    cited = {(name, n) for name, text in texts.items() for n in cited_sections(text)}
    assert cited, "no file cites docs/reference.md: is the citation pattern still right?"
    missing = sorted(f"{name}: section {n}" for name, n in cited if n not in sections)
    assert not missing, f"docs/reference.md has sections {sorted(sections)}; cited but absent: {missing}"


def test_docs_named_in_modules_exist(texts):
    named = {(name, doc) for name, text in texts.items() if name.endswith(".py")
             for doc in DOC_PATH.findall(text)}
    assert named
    missing = sorted(f"{name}: docs/{doc}" for name, doc in named if not (REPO / "docs" / doc).is_file())
    assert not missing, f"docs named in code that do not exist: {missing}"
