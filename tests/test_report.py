"""The report: rows collected from git like `dvc exp show` lists them, and the paper's layouts.

The real `dvc exp run` path is tested end to end in tests/test_experiments.py; here a small git
repository with hand-written metrics shows that every number lands in the right row.
"""

import json
import subprocess

import pytest
import yaml

from hrp_pipeline.report import Revision, changed_params, collect_revisions, condition, render

TASKS = ["drawer-open-v3", "hammer-v3"]


def eval_table(base: float, hrp: float) -> dict:
    cell = lambda m: {"mean": m, "stderr": 0.1, "n": 4}  # noqa: E731
    return {enc: {**{t: cell(v) for t in TASKS}, "average": cell(v)} for enc, v in (("base", base), ("hrp", hrp))}


PARAMS = {"lambda_ct": 0.005, "lambda_hand": 0.5, "lambda_obj": 0.05, "finetune_scheme": "layernorm",
          "seeds": [0], "encoder": {"init": "mae", "arch": "tiny", "mae": {"steps": 200}},
          "sim": {"eval_episodes": 3}}


def write(root, params: dict, table: dict) -> None:
    (root / "metrics").mkdir(exist_ok=True)
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    (root / "metrics" / "eval.json").write_text(json.dumps(table))


@pytest.fixture
def repo(tmp_path, monkeypatch):
    for var in ("DVC_EXP_NAME", "DVC_EXP_BASELINE_REV", "DVC_ROOT"):
        monkeypatch.delenv(var, raising=False)

    def git(*args: str) -> str:
        return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@e", *args], cwd=tmp_path,
                              check=True, capture_output=True, text=True).stdout.strip()

    git("init", "-q", "-b", "main")
    write(tmp_path, PARAMS, eval_table(0.40, 0.50))
    git("add", "-A")
    git("commit", "-q", "-m", "baseline")
    baseline = git("rev-parse", "HEAD")
    # An experiment as `dvc exp run` stores it: a commit on top of the baseline, under refs/exps.
    write(tmp_path, {**PARAMS, "lambda_hand": 0}, eval_table(0.40, 0.30))
    git("commit", "-q", "-am", "exp")
    git("update-ref", f"refs/exps/{baseline[:2]}/{baseline[2:]}/no-hand", git("rev-parse", "HEAD"))
    git("reset", "-q", "--hard", baseline)
    # An experiment of another baseline must not show up.
    git("update-ref", f"refs/exps/ff/{'0' * 38}/elsewhere", git("rev-parse", "HEAD"))
    return tmp_path, baseline


def averages(revisions):
    return {r.name: (r.eval["base"]["average"]["mean"], r.eval["hrp"]["average"]["mean"]) for r in revisions}


def test_rows_are_the_baseline_its_experiments_and_a_changed_workspace(repo, monkeypatch):
    root, baseline = repo
    # The workspace as it was committed: one row, named by the branch, also the workspace.
    revisions = collect_revisions(root)
    assert averages(revisions) == {"main": (0.40, 0.50), "no-hand": (0.40, 0.30)}
    assert revisions[0].also == ["workspace"] and revisions[0].rev == baseline
    # A changed workspace is a row of its own...
    write(root, {**PARAMS, "lambda_obj": 0}, eval_table(0.40, 0.20))
    assert averages(collect_revisions(root)) == {"main": (0.40, 0.50), "no-hand": (0.40, 0.30),
                                                 "workspace": (0.40, 0.20)}
    # ... and inside `dvc exp run` it is that experiment, named as DVC names it.
    monkeypatch.setenv("DVC_EXP_NAME", "no-object")
    monkeypatch.setenv("DVC_EXP_BASELINE_REV", baseline)
    assert [r.name for r in collect_revisions(root)] == ["main", "no-hand", "no-object"]
    # Re-running an experiment of the same name replaces its stored row.
    monkeypatch.setenv("DVC_EXP_NAME", "no-hand")
    assert averages(collect_revisions(root)) == {"main": (0.40, 0.50), "no-hand": (0.40, 0.20)}


def test_without_git_the_workspace_is_the_only_row(tmp_path, monkeypatch):
    for var in ("DVC_EXP_NAME", "DVC_EXP_BASELINE_REV", "DVC_ROOT"):
        monkeypatch.delenv(var, raising=False)
    write(tmp_path, PARAMS, eval_table(0.1, 0.2))
    assert averages(collect_revisions(tmp_path)) == {"workspace": (0.1, 0.2)}


def test_conditions_name_the_paper_ablations():
    assert condition(PARAMS) == "Ours"
    assert condition({**PARAMS, "lambda_ct": 0}) == "No Contact"
    assert condition({**PARAMS, "lambda_hand": 0}) == "No Hand"
    assert condition({**PARAMS, "lambda_obj": 0.0}) == "No Object"
    assert condition({**PARAMS, "lambda_obj": 0, "lambda_hand": 0}) == "λ_ct=0.005, λ_hand=0, λ_obj=0"
    assert changed_params({**PARAMS, "sim": {"eval_episodes": 5}}, PARAMS) == {"sim.eval_episodes": 5}


def revision(name: str, rev: str, base: float, hrp: float, **changes) -> Revision:
    params = {**PARAMS, **changes}
    lock = {"stages": {"extract": {"outs": [{"path": "data/labels", "md5": f"{name}-labels.dir"},
                                            {"path": "metrics/labels.json", "md5": "not-data"}]}}}
    return Revision(name, rev, params, eval_table(base, hrp), {"object_iou_median": 0.93}, lock)


def test_the_report_puts_each_number_in_its_row_in_the_paper_layout():
    revisions = [revision("main", "a" * 40, 0.40, 0.50), revision("no-hand", "b" * 40, 0.40, 0.30, lambda_hand=0),
                 revision("all-weights", "c" * 40, 0.40, 0.45, finetune_scheme="all"),
                 # differs in more than the loss weights: not part of the loss ablation
                 revision("other", "workspace", 0.10, 0.20, lambda_ct=0, sim={"eval_episodes": 9})]
    text = render(revisions, {"experiments": "x.png"})
    summary = text.split("## Experiments", 1)[1].split("\n## ", 1)[0]
    # Revisions without reference rows or a paired test (older ones) show dashes there.
    assert "| main | (baseline) | 1 x 3 | — | — | — | 0.40 ± 0.10 | 0.50 ± 0.10 | +0.10 | — | — | — |" in summary
    assert "| no-hand | lambda_hand=0 | 1 x 3 | — | — | — | 0.40 ± 0.10 | 0.30 ± 0.10 | -0.10 |" in summary
    assert "| all-weights | finetune_scheme=all |" in summary
    assert "| other | lambda_ct=0, sim.eval_episodes=9 | 1 x 9 | — | — | — | 0.10 ± 0.10 | 0.20 ± 0.10 | +0.10 |" in summary
    loss = text.split("## Loss ablation", 1)[1].split("\n## ", 1)[0]
    assert "| No Hand | no-hand | 0.30 ± 0.10 | 0.30 ± 0.10 | 0.30 ± 0.10 |" in loss
    assert "| Ours | main |" in loss and "other" not in loss and "all-weights" not in loss
    finetune = text.split("## Fine-tuning ablation", 1)[1].split("\n## ", 1)[0]
    assert "| All Weights | all-weights | 0.45 ± 0.10 |" in finetune and "| LayerNorm (Ours) | main |" in finetune
    section = text.split("## no-hand\n", 1)[1].split("\n## ", 1)[0]
    assert "| MAE, here (ViT-Ti/16, 200 steps) | Baseline | 0.40 ± 0.10 | 0.40 ± 0.10 | 0.40 ± 0.10 |" in section
    assert "|  | + HRP (Ours) | 0.30 ± 0.10 | 0.30 ± 0.10 | 0.30 ± 0.10 |" in section
    assert "Rerun: `dvc exp apply no-hand && dvc repro`" in section
    assert "`no-hand-labels.dir`" in section and "not-data" not in section
    assert "lambda_hand: 0" in section  # its full params
    assert "Rerun: `git checkout aaaaaaaaaaaa && dvc repro`" in text
    assert "Rerun: `dvc exp run -S lambda_ct=0 -S sim.eval_episodes=9`" in text


def test_the_paired_test_and_the_reference_rows_land_in_the_report():
    from hrp_pipeline.evaluation import paired_table

    # 10 starts of one seed per task: HRP succeeds on 8 starts where base fails, base on none.
    rows = [{"encoder": enc, "task": t, "seed": 0, "seeds": list(range(10)),
             "successes": [i < (9 if enc == "hrp" else 1) for i in range(10)]} for enc in ("base", "hrp") for t in TASKS]
    paired = paired_table(rows, TASKS)
    pooled = paired["hrp-base"]["average"]
    assert (pooled["only_first"], pooled["only_second"], pooled["n"]) == (16, 0, 20)
    assert pooled["p_value"] == pytest.approx(2 * 0.5**16) and pooled["mcnemar_verdict"] == "better"
    # These policies differ (McNemar), but one seed of two tasks is 2 clusters: the method cannot be tested.
    assert pooled["clustered"]["clusters"] == len(TASKS) and pooled["verdict"] == "too few clusters"
    r = revision("main", "a" * 40, 0.10, 0.90)
    r.eval = {**r.eval, "proprio": eval_table(0.05, 0.05)["base"], "random": eval_table(0.02, 0.02)["base"],
              "pose": eval_table(0.95, 0.95)["base"]}
    r.paired = paired
    text = render([r], {})
    summary = text.split("## Experiments", 1)[1].split("\n## ", 1)[0]
    assert ("| main | (baseline) | 1 x 3 | 0.05 ± 0.10 | 0.95 ± 0.10 | 0.02 ± 0.10 | 0.10 ± 0.10 | 0.90 ± 0.10 | +0.80 |"
            in summary)
    assert "exact McNemar" in summary and "| too few clusters |" in summary
    section = text.split("## main\n", 1)[1].split("\n## ", 1)[0]
    methods = [line.split(" | ")[1] for line in section.splitlines() if line.startswith("| ") and "±" in line]
    assert methods == ["Reference: no image (proprio only)", "Reference: true object and goal pose (privileged)",
                       "Reference: random-init encoder", "Baseline", "+ HRP (Ours)"]  # the controls first
    assert "| drawer-open | +0.80 |" in section and "| 8 / 0 | 10 |" in section
    assert "In words: HRP − base = +0.80" in section and "HRP is better than base" in section
    assert "| all tasks, seed-aware | +0.80 |" in section and "| 2 clusters |" in section
