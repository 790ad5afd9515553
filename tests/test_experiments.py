"""The whole pipeline through real `dvc repro` and `dvc exp run`, tiny everything: ablations
re-run exactly the affected stages, and the report agrees with `dvc exp show`."""

import json
import re
import sys
from pathlib import Path

import pytest
import yaml

from tests.helpers import commit, copy_repo, dvc

pytestmark = [pytest.mark.dvc, pytest.mark.slow, pytest.mark.render]
TASK = "button-press-topdown-v3"
TINY = {
    "ingest": {"synthetic": {"n_clips": 2, "frames_per_clip": 40}},
    "detect": {"workers": 1},
    "extract": {"workers": 1},
    "encoder": {"image_size": 32, "bf16": False, "mae": {"steps": 2, "batch_size": 4, "decoder_dim": 32,
                                                         "decoder_depth": 1, "checkpoint_every": 1, "log_every": 1}},
    "pretrain": {"steps": 2, "batch_size": 4, "bf16": False, "head_hidden": 16, "checkpoint_every": 1,
                 "log_every": 1},
    "sim": {"tasks": [TASK], "image_size": 32, "demos_per_task": 1, "eval_episodes": 1, "horizon": 50, "workers": 1},
    "policy": {"steps": 10, "batch_size": 8, "hidden": [16, 16], "log_every": 5},
}


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """A copy of the repository, tiny params, after `dvc repro` with its results committed (the
    state of a clone after `make run`)."""
    root = tmp_path_factory.mktemp("experiments") / "repo"
    run = copy_repo(root, TINY)
    out = dvc(run, "repro")
    commit(run, "results")
    return root, run, out


def report_rows(root: Path, name: str = "results.md") -> dict[str, tuple[float, float]]:
    """Experiment name -> (baseline avg., + HRP avg.) from the report's summary table."""
    text = (root / "reports" / name).read_text()
    summary = text.split("## Experiments", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in summary.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        # name, params, seeds x episodes, no image, true pose, random encoder, base, HRP, Δ, CI, p, verdict
        if len(cells) == 12 and re.fullmatch(r"[\d.]+ ± [\d.]+", cells[6]):
            for name in cells[0].split(", "):
                rows[name] = (float(cells[6].split(" ± ")[0]), float(cells[7].split(" ± ")[0]))
    return rows


def exp_show(run) -> dict[str, tuple[float, float]]:
    """Experiment name (or branch) -> (base, hrp) average success from `dvc exp show --json`."""
    found = {}

    def visit(node):
        if isinstance(node, dict):
            data = node.get("data")
            if isinstance(data, dict) and "metrics" in data:
                table = data["metrics"].get("metrics/eval.json", {}).get("data")
                if table:
                    name = node.get("name") or data.get("name") or node.get("rev") or data.get("rev")
                    found[name] = (table["base"]["average"]["mean"], table["hrp"]["average"]["mean"])
            for value in node.values():
                visit(value)
        elif isinstance(node, list):
            for value in node:
                visit(value)

    visit(json.loads(dvc(run, "exp", "show", "--json")))
    return found


def ran(out: str) -> set[str]:
    return set(re.findall(r"Running stage '([^']+)'", out))


def test_repro_runs_every_stage_and_writes_the_report(project):
    root, _, out = project
    assert {"ingest", "detect", "extract", "base_encoder", "pretrain", "demos", "train_policy@base-0",
            "train_policy@hrp-0", "train_reference@proprio-0", "train_reference@pose-0", "evaluate", "probe",
            "report"} <= ran(out)
    text = (root / "reports" / "results.md").read_text()
    assert "| Initial representation | Method |" in text and "+ HRP (Ours)" in text
    assert "pooled over policy seeds and evaluation episodes" in text
    assert (root / "reports" / "results-experiments.png").stat().st_size > 1000
    assert (root / "reports" / "results-labels.png").stat().st_size > 1000
    lock = yaml.safe_load((root / "dvc.lock").read_text())
    labels_md5 = next(o["md5"] for o in lock["stages"]["extract"]["outs"] if o["path"] == "data/labels")
    assert f"`{labels_md5}`" in text  # the data hash behind the numbers
    assert list(report_rows(root)) == ["workspace"]


def test_ablations_rerun_only_what_they_change_and_the_report_agrees_with_exp_show(project):
    root, run, _ = project
    out = dvc(run, "exp", "run", "-n", "no-hand", "-S", "lambda_hand=0")
    assert ran(out) == {"pretrain", "train_policy@hrp-0", "evaluate", "probe", "report"}, out
    # evaluate re-runs, but rolls out only HRP: base and the references come from the rollout cache.
    assert "3 rollout(s) from the rollout cache" in out, out
    rows = report_rows(root)
    assert set(rows) == {"main", "no-hand"}
    shown = exp_show(run)
    for name, (base, hrp) in rows.items():
        assert shown[name] == pytest.approx((base, hrp), abs=0.005), (name, shown)
    text = (root / "reports" / "results.md").read_text()
    assert "## Loss ablation" in text and "| No Hand | no-hand |" in text and "| Ours | main |" in text
    assert "Rerun: `dvc exp run -S lambda_hand=0`" in text

    # More seeds would train only the new seed's policies (the pooling itself is tested in
    # tests/policy/test_stages.py); `dvc repro --dry` says what would run, without running it.
    params = root / "params.yaml"
    saved = params.read_text()
    params.write_text(yaml.safe_dump({**yaml.safe_load(saved), "seeds": [0, 1]}, sort_keys=False))
    try:
        out = dvc(run, "repro", "--dry")
    finally:
        params.write_text(saved)
    references = {f"train_reference@{ref}-1" for ref in yaml.safe_load(saved)["sim"]["references"]}
    assert references, "the default trains at least one reference policy"
    assert ran(out) == {"train_policy@base-1", "train_policy@hrp-1", *references,
                        "evaluate", "report"}, out


def test_a_queued_experiment_runs_and_the_combined_report_lists_every_experiment(project):
    root, run, _ = project
    # `dvc exp run` leaves the last experiment's params in the workspace: queue from the baseline's.
    assert run("git", "checkout", "--", "params.yaml").returncode == 0
    dvc(run, "exp", "run", "--queue", "-n", "all-weights", "-S", "finetune_scheme=all")
    dvc(run, "exp", "run", "--run-all", "-j", "1")
    shown = exp_show(run)
    assert {"main", "no-hand", "all-weights"} <= set(shown), shown
    # The combined report, outside the pipeline (each queued run wrote its own copy).
    result = run(str(Path(sys.executable).with_name("hrp-pipeline")), "report", "--out", "reports/all.md")
    assert result.returncode == 0, result.stdout + result.stderr
    text = (root / "reports" / "all.md").read_text()
    assert "| All Weights | all-weights |" in text and "| LayerNorm (Ours) | main |" in text
    assert "| No Hand | no-hand |" in text
    rows = report_rows(root, "all.md")
    for name in ("main", "no-hand", "all-weights"):
        assert shown[name] == pytest.approx(rows[name], abs=0.005)
