"""The README's study table is what the kept per-rollout rows say (reports/study/NAME/eval_episodes.json),
and so are its sentences on the kept screens (reports/study/screens/NAME/eval_episodes.json) and
its planning figures (the clusters power 0.8 would take).

Every row of the table "The study" is recomputed here from the rows alone, with the same code as
`hrp-pipeline show-results --episodes`, and compared with the README's text to its printed digits.
"""

from __future__ import annotations

import json
import re

import pytest

from hrp_pipeline.evaluation import IMAGE_TASKS, tables_from_episodes
from tests.conftest import REPO

COMPARISONS = {  # a study table's row label -> (experiment, comparison)
    "base − no image": ("study", "base-proprio"),
    "base − random-init encoder": ("study", "base-random"),
    "HRP − base": ("study", "hrp-base"),
    "HRP on true labels − base (`study-truth`)": ("study-truth", "hrp-base"),
}
KEPT = {"": "", " (seeds 20-24)": "mae1000-flash/", " (five tasks)": "mae1000-5tasks/", " (200 steps)": "mae200/"}  # label suffix -> folder
ROWS = {  # README row label -> (kept experiment, comparison)
    label + suffix: (folder + experiment, comparison)
    for suffix, folder in KEPT.items() for label, (experiment, comparison) in COMPARISONS.items()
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


SCREENS = {  # a README sentence on a kept screen (however the README wraps it) -> (screen, FIRST, SECOND)
    "read 0.25 against 0.14 for a random-init encoder pooled the same way: +0.11 (+0.05 to +0.17, seed-aware p = 0.0029":
        ("kp", "kp", "kp_random"),
    "only +0.03 over `grid2` base (p = 0.31)": ("kp", "kp", "base"),
    "+0.07 over no image (p = 0.088)": ("kp", "kp", "proprio"),
    "did not help base (-0.03, p = 0.73": ("copies4", "copies4", "base"),
    "0.13 against base's 0.24, -0.11 (-0.26 to +0.03, p = 0.20)": ("mix", "mix", "base"),
    "0.13 against 0.15 for random-init, -0.02 (-0.11 to +0.07, p = 0.82": ("mix", "mix", "random"),
    "base read 0.33 against 0.28 for random-init, +0.05 (-0.06 to +0.15, p = 0.45": ("steps5k", "base", "random"),
    "edrop read 0.22 against 0.15 for its random-init encoder, +0.07 (-0.04 to +0.19, p = 0.31":
        ("edrop", "edrop", "edrop_random"),
    "-0.02 over base (p = 0.86": ("edrop", "edrop", "base"),
    "read 0.23 against 0.24 for that study's base, -0.01 (-0.11 to +0.11, p = 1.0": ("current", "current", "base"),
    "edrop read 0.22 against 0.23 for `current`'s base, -0.01 (-0.12 to +0.09, p = 0.92": ("current", "edrop", "current"),
    "read 0.36 against 0.17 without them, +0.19 (+0.11 to +0.27, p = 0.0010": ("host", "pca16", "host"),
    "0.36 against 0.12 for no image, +0.24 (+0.12 to +0.37, p = 0.0015": ("host", "pca16", "proprio"),
    "read 0.29 against the earlier study's 0.15 for random-init, +0.14 (+0.06 to +0.23, p = 0.0092":
        ("host", "pca16_random", "random"),
    "0.36 against 0.29 for random-init read through 16 components, +0.07 (-0.01 to +0.14, p = 0.14":
        ("host", "pca16", "pca16_random"),
    "+0.06 over the 200-step base (-0.02 to +0.15, p = 0.25": ("mae1000held", "mae1000held", "base"),
}


@pytest.mark.parametrize("sentence", list(SCREENS))
def test_the_readme_screen_numbers_are_recomputed_from_the_kept_rollouts(sentence):
    """Each number of the README's sentences on the screens is what reports/study/screens/NAME says."""
    assert sentence in " ".join((REPO / "README.md").read_text().split())  # line breaks read as spaces
    screen, first, second = SCREENS[sentence]
    rows = json.loads((REPO / "reports" / "study" / "screens" / screen / "eval_episodes.json").read_text())
    _check_sentence(sentence, rows, first, second, interval_always=False)


def _check_sentence(sentence: str, rows: list[dict], first: str, second: str, interval_always: bool) -> None:
    """The sentence's numbers are FIRST − SECOND's over ``rows``, each in its place: where it says
    "against", the two success rates first; then the difference, the interval (where the sentence
    has one: always, with ``interval_always`` or "against") and p last."""
    table, pairs = tables_from_episodes(rows, ((first, second),))
    test = pairs[f"{first}-{second}"]["average"]["clustered"]
    numbers = re.findall(r"[-+]?\d+\.\d+", sentence)
    rates = 2 if "against" in sentence else 0
    if rates:  # the two success rates, pooled over the rows' tasks
        assert numbers[:2] == [f"{table[first]['average']['mean']:.2f}", f"{table[second]['average']['mean']:.2f}"]
    assert numbers[rates] == f"{test['delta']:+.2f}"
    assert numbers[-1] == f"{test['p_value']:#.2g}"  # printed as the study rows print it (0.080, not 0.08)
    if rates or interval_always:
        assert len(numbers) == rates + 4
    if len(numbers) == rates + 4:
        assert numbers[rates + 1:rates + 3] == [f"{test['ci_low']:+.2f}", f"{test['ci_high']:+.2f}"]
    else:
        assert len(numbers) == rates + 2, f"unexpected numbers in {sentence!r}: {numbers}"


THREE_STUDIES = ("mae1000-5tasks/study", "mae1000-flash/study", "study")  # the 1,000-step default's studies
STUDY_TASKS = {  # a README sentence on kept studies' tasks that need the image -> (experiments pooled, FIRST, SECOND)
    "base read 0.37 against 0.29 for random-init, +0.08 (+0.01 to +0.14, seed-aware p = 0.063":
        (("mae200/study",), "base", "random"),
    "base read 0.41 against 0.37 for random-init, +0.04 (-0.06 to +0.12, p = 0.52": (("seeds59",), "base", "random"),
    "base read 0.39 against 0.33 for random-init, +0.06 (+0.00 to +0.11, p = 0.072":
        (("mae200/study", "seeds59"), "base", "random"),
    "HRP − base -0.01 (-0.06 to +0.04, p = 0.84": (("mae200/study", "seeds59"), "hrp", "base"),
    "base read 0.36 against 0.32 for random-init, +0.05 (+0.01 to +0.08, p = 0.021":
        (("mae200/study", "seeds59", "seeds1014", "seeds1519"), "base", "random"),
    "HRP − base is -0.01 (-0.04 to +0.03, p = 0.69": (("mae200/study", "seeds59", "seeds1014", "seeds1519"), "hrp", "base"),
    "base read 0.47 against 0.37 for random-init, +0.10 (+0.02 to +0.18, seed-aware p = 0.051":
        (("mae1000-5tasks/study",), "base", "random"),
    "on the image tasks -0.06 (-0.14 to +0.02, p = 0.21": (("mae1000-5tasks/study",), "hrp", "base"),
    "on the image tasks -0.04 (-0.10 to +0.02, p = 0.25": (("mae1000-5tasks/study-truth",), "hrp", "base"),
    "base read 0.38 against 0.27 for a random-init encoder of the same architecture read the same way, +0.12 (+0.02 to +0.22, seed-aware p = 0.040":
        (("mae1000-flash/study",), "base", "random"),
    "base read 0.42 against 0.31 for random-init, +0.11 (+0.04 to +0.18, seed-aware p = 0.0047":
        (("mae1000-5tasks/study", "mae1000-flash/study"), "base", "random"),
    "HRP − base is -0.00 (-0.06 to +0.06, p = 1.0": (("mae1000-5tasks/study", "mae1000-flash/study"), "hrp", "base"),
    "HRP − random-init: +0.15 (+0.08 to +0.22, p = 0.0028": (("mae1000-flash/study",), "hrp", "random"),
    # The third study (reports/study/study/PLAN.md) and the pooled reading it fixed in advance.
    "base read 0.39 against 0.28 for a random-init encoder of the same architecture read the same way, +0.11 (+0.03 to +0.19, seed-aware p = 0.023":
        (("study",), "base", "random"),
    "base read 0.41 against 0.29 for random-init, +0.11 (+0.06 to +0.16, seed-aware p = 0.00030":
        (THREE_STUDIES, "base", "random"),
    "HRP − base +0.02 (-0.03 to +0.07, p = 0.56": (THREE_STUDIES, "hrp", "base"),
    "the three `study-truth` runs, +0.00 (-0.05 to +0.05, p = 1.0": (tuple(f"{s}-truth" for s in THREE_STUDIES), "hrp", "base"),
    "HRP − random-init: +0.16 (+0.08 to +0.24, p = 0.0020": (("study",), "hrp", "random"),
}

#: The first pass of the study at seeds 20-24 (reports/study/mae1000-flash/study/PLAN.md, "Outcome"):
#: its 16 episodes per (task, seed), the kept rows' episodes 0-15.
FIRST_PASS = {
    "random-init +0.12 (+0.00 to +0.23, p = 0.079": ("mae1000-flash/study", "base", "random"),
}


@pytest.mark.parametrize("sentence", list(FIRST_PASS))
def test_the_readme_first_pass_numbers_are_the_kept_rows_first_16_episodes(sentence):
    assert sentence in " ".join((REPO / "README.md").read_text().split())
    experiment, first, second = FIRST_PASS[sentence]
    rows = json.loads((REPO / "reports" / "study" / experiment / "eval_episodes.json").read_text())
    _check_sentence(sentence, [r for r in rows if r["episode"] < 16], first, second, interval_always=True)


@pytest.mark.parametrize("sentence", list(STUDY_TASKS))
def test_the_readme_image_task_numbers_are_recomputed_from_the_kept_rollouts(sentence):
    """As `show-results --tasks assembly --tasks bin-picking --tasks hammer` gives them."""
    assert sentence in " ".join((REPO / "README.md").read_text().split())
    experiments, first, second = STUDY_TASKS[sentence]
    rows = [r for experiment in experiments
            for r in json.loads((REPO / "reports" / "study" / experiment / "eval_episodes.json").read_text())]
    _check_sentence(sentence, [r for r in rows if f"{r['task']}-v3" in IMAGE_TASKS], first, second, interval_always=True)


PLANS = {  # a README sentence's planning figures -> (experiment, [(comparison, episodes per cluster, clusters)])
    "about 61 (task, seed) clusters for HRP − base and 73 for base − random-init at 12 episodes each":
        ("mae200/study", [("hrp-base", 12, 61), ("base-random", 12, 73)]),
    "at 30 episodes each, 33 and 41 clusters": ("mae200/study", [("hrp-base", 30, 33), ("base-random", 30, 41)]),
}


@pytest.mark.parametrize("sentence", list(PLANS))
def test_the_readme_planning_figures_are_recomputed_from_the_kept_rollouts(sentence):
    """The clusters that power 0.8 for a 0.05 difference would take, as `show-results --plan-episodes`
    gives them from the kept rows."""
    from hrp_pipeline.sim.paired import clusters_needed

    assert sentence in " ".join((REPO / "README.md").read_text().split())
    experiment, figures = PLANS[sentence]
    rows = json.loads((REPO / "reports" / "study" / experiment / "eval_episodes.json").read_text())
    _, pairs = tables_from_episodes(rows)
    for comparison, episodes, clusters in figures:
        assert clusters_needed(pairs[comparison]["average"]["clustered"], episodes) == clusters


def test_the_readme_make_run_table_is_the_committed_result():
    """The README's table under "The result of `make run`" is format_table of metrics/eval.json, line
    for line (so the committed result and the README cannot drift apart)."""
    from hrp_pipeline.evaluation import format_table

    readme = (REPO / "README.md").read_text()
    section = readme.split("## The result of `make run`", 1)[1]
    block = section.split("```\n", 2)[1]
    table = json.loads((REPO / "metrics" / "eval.json").read_text())
    tasks = [task for task in table["base"] if task != "average"]
    assert block.rstrip("\n") == format_table(table, tasks).rstrip("\n")
