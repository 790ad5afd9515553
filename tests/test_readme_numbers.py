"""The README's study table is what the kept per-rollout rows say (reports/study/NAME/eval_episodes.json).

Every row of the table "The study" is recomputed here from the rows alone, with the same code as
`hrp-pipeline show-results --episodes`, and compared with the README's text to its printed digits.
"""

from __future__ import annotations

import json
import re

import pytest

from hrp_pipeline.evaluation import tables_from_episodes
from tests.conftest import REPO

ROWS = {  # README row label -> (kept experiment, comparison)
    "base − no image": ("study", "base-proprio"),
    "base − random-init encoder": ("study", "base-random"),
    "HRP − base": ("study", "hrp-base"),
    "HRP on true labels − base (`study-truth`)": ("study-truth", "hrp-base"),
}


def _row(label: str) -> list[str]:
    readme = (REPO / "README.md").read_text()
    match = re.search(rf"^\| {re.escape(label)} \| (.+) \|$", readme, flags=re.M)
    assert match, f"README has no study row {label!r}"
    return [cell.strip() for cell in match[1].split("|")]


@pytest.mark.parametrize("label", list(ROWS))
def test_the_readme_study_rows_are_recomputed_from_the_kept_rollouts(label):
    experiment, comparison = ROWS[label]
    rows = json.loads((REPO / "reports" / "study" / experiment / "eval_episodes.json").read_text())
    _, pairs = tables_from_episodes(rows)
    test = pairs[comparison]["average"]["clustered"]
    difference, interval, p, power, _verdict = _row(label)
    assert difference == f"{test['delta']:+.2f}"
    assert interval == f"{test['ci_low']:+.2f} to {test['ci_high']:+.2f}"
    assert p == f"{test['p_value']:#.2g}"
    assert power == f"{test['power_at_0.05']:.2f}"
