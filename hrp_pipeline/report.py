"""The ``report`` stage: ``reports/results.md``, every experiment of the baseline in the paper's layout.

The rows are the ones ``dvc exp show`` lists, read from the same files: the baseline commit, every
experiment stored for it (``refs/exps/...``, as ``dvc exp run`` commits them) and the workspace
(the run that writes the report; inside ``dvc exp run`` it is that experiment, named by DVC's
``DVC_EXP_NAME``). Each revision contributes its ``params.yaml``, ``metrics/*.json`` and
``dvc.lock`` (the content hashes of the data and models behind its numbers). The workspace row
is dropped when another row has the same params and results (``make run`` on an unchanged
checkout reproduces the baseline).

Tables: one per experiment (initial representation x method, success per task and average,
± standard error, like the paper's sim table, with the reference rows first: no image and a
random-init encoder, from the same starts), the paired difference HRP minus base per task with
its 95% interval, exact McNemar p-value and verdict (``metrics/eval_paired.json``), then the paper's two ablation tables wherever
experiments differ only in the loss weights (the loss ablation) or only in the fine-tuning scheme
(LayerNorm vs all weights), the label QA of every revision, and how to rerun each row.
"""

from __future__ import annotations

import json
import os
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from hrp_pipeline import atomic
from hrp_pipeline.config import PAPER_LAMBDAS
from hrp_pipeline.sim.paired import POLICY_WORDS, describe, mcnemar_view
from hrp_pipeline.sim.state import PROBE_TARGETS

#: The report prints every param of every row: dvc.yaml lists all of params.yaml for it.
PARAMS = ("future_offset", "lambda_ct", "lambda_hand", "lambda_obj", "finetune_scheme", "seeds", "ingest", "detect",
          "extract", "encoder", "pretrain", "sim", "policy", "probe")
#: The paper's loss weights (Eq. 1): the "Ours" condition of its loss ablation.
DROPPED = {"lambda_ct": "No Contact", "lambda_hand": "No Hand", "lambda_obj": "No Object"}
FORMAT_NAMES = {"mae": "MAE", "vc1": "VC-1", "mvp": "MVP", "dino": "DINO", "clip": "CLIP", "hrp": "HRP (released)",
                "timm": "timm ViT", "native": "native"}
METHODS = {"proprio": "Reference: no image (proprio only)", "pose": "Reference: true object and goal pose (privileged)",
           "random": "Reference: random-init encoder",
           "base": "Baseline", "hrp": "+ HRP (Ours)"}
PAIRED_NOTE = ("The paired difference: every (policy seed, episode start) is evaluated with both the base and the "
               "HRP policy, so each start is a pair of 0/1 outcomes. The p-value is the exact McNemar test "
               "(two-sided binomial test of the pairs where only HRP succeeds against those where only base "
               "succeeds): valid for binary outcomes at any sample size, where a paired t-test's normal "
               "approximation is not. The 95% interval of HRP − base is Newcombe's hybrid score interval for "
               "paired proportions (good coverage at small n and rates near 0 or 1). Verdict: better or worse "
               "when p < 0.05, else not distinguishable at that sample size; tasks are not corrected for "
               "multiplicity, the pooled row (all tasks) is the primary comparison. McNemar treats the pairs as "
               "independent: it compares these trained policies. The experiments table's pooled Δ, interval, p "
               "and verdict are the seed-aware test instead: a sign-flip permutation test over (task, policy "
               "seed) clusters, the unit trained once, with a cluster-bootstrap interval; with k clusters the "
               "smallest possible p is 2 / 2^k, so one seed of the default's three tasks (3 clusters, 0.25) "
               "cannot reach 0.05 (\"too few clusters\").")
SCHEMES = {"layernorm": "LayerNorm (Ours)", "all": "All Weights"}
QA_KEYS = ("wrist_error_frac_median", "object_iou_median", "contact_error_frac_median",
           "homography_error_px_median", "n_samples")
STDERR_NOTE = ("± is the standard error of the mean success over every rollout of the cell, pooled over policy "
               "seeds and evaluation episodes (n = seeds x episodes per task; seeds x episodes x tasks for the "
               "average). Each seed trains its own policy and is evaluated from its own episode starts; base and "
               "HRP policies of a seed share their starts.")


@dataclass
class Revision:
    """One row of ``dvc exp show``: a name, where it lives and the files behind its numbers."""

    name: str
    rev: str  # a commit, or "workspace"
    params: dict[str, Any]
    eval: dict[str, Any]
    labels_qa: dict[str, Any] = field(default_factory=dict)
    lock: dict[str, Any] = field(default_factory=dict)
    also: list[str] = field(default_factory=list)  # other names of the same results
    paired: dict[str, Any] = field(default_factory=dict)  # metrics/eval_paired.json ({} for older revisions)
    probe: dict[str, Any] = field(default_factory=dict)  # metrics/probe.json ({} for older revisions)

    @property
    def tasks(self) -> list[str]:
        return [k for k in next(iter(self.eval.values())) if k != "average"]


def _git(root: Path, *args: str) -> str | None:
    try:
        result = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True)
    except FileNotFoundError:
        return None
    return result.stdout if result.returncode == 0 else None


def _read_revision(root: Path, rev: str, name: str) -> Revision | None:
    def read(path: str) -> str | None:
        if rev == "workspace":
            file = root / path
            return file.read_text() if file.exists() else None
        return _git(root, "show", f"{rev}:{path}")

    evaluation = read("metrics/eval.json")
    params = read("params.yaml")
    if evaluation is None or params is None:
        return None
    return Revision(name, rev, yaml.safe_load(params) or {}, json.loads(evaluation),
                    json.loads(read("metrics/labels_qa.json") or "{}"), yaml.safe_load(read("dvc.lock") or "{}") or {},
                    paired=json.loads(read("metrics/eval_paired.json") or "{}"),
                    probe=json.loads(read("metrics/probe.json") or "{}"))


def collect_revisions(root: str | Path = ".") -> list[Revision]:
    """The baseline, its experiments and the workspace, in the order ``dvc exp show`` lists them.

    Inside ``dvc exp run`` (even in a queue's temporary copy), DVC's ``DVC_ROOT`` and
    ``DVC_EXP_BASELINE_REV`` say which repository and baseline the experiments belong to.
    """
    root = Path(root)
    git_root = Path(os.environ.get("DVC_ROOT", root))
    baseline = os.environ.get("DVC_EXP_BASELINE_REV") or (_git(git_root, "rev-parse", "HEAD") or "").strip()
    current = os.environ.get("DVC_EXP_NAME")
    revisions: list[Revision] = []
    if baseline:
        # Named like `dvc exp show` names it: a branch at the baseline (HEAD is detached during
        # `dvc exp run`), else the short commit.
        branches = (_git(git_root, "for-each-ref", "--points-at", baseline, "--format=%(refname:short)",
                         "refs/heads") or "").split()
        label = branches[0] if branches else baseline[:7]
        if (row := _read_revision(git_root, baseline, label)) is not None:
            revisions.append(row)
        refs = []
        for line in (_git(git_root, "for-each-ref", "--format=%(refname) %(objectname) %(committerdate:unix)",
                          "refs/exps") or "").splitlines():
            ref, sha, when = line.split()
            parts = ref.split("/")  # refs/exps/<baseline[:2]>/<baseline[2:]>/<name>
            if len(parts) == 5 and parts[2] + parts[3] == baseline and parts[4] != current:
                refs.append((int(when), parts[4], sha))
        for _, name, sha in sorted(refs):
            if (row := _read_revision(git_root, sha, name)) is not None:
                revisions.append(row)
    workspace = _read_revision(root, "workspace", current or "workspace")
    if workspace is not None:
        same = [r for r in revisions if r.params == workspace.params and r.eval == workspace.eval]
        if same:
            same[0].also.append(workspace.name)
        else:
            revisions.append(workspace)
    return revisions


# ---------------------------------------------------------------------------------------------
# What a revision is, in the paper's words


def initial_representation(params: dict) -> str:
    encoder = params.get("encoder", {})
    init, arch = encoder.get("init", "mae"), {"tiny": "Ti", "small": "S", "base": "B"}.get(encoder.get("arch"), "?")
    if init == "checkpoint":
        return f"{FORMAT_NAMES.get(encoder.get('format'), encoder.get('format'))} ({Path(encoder['checkpoint']).name})"
    if init == "random":
        return f"Random init (ViT-{arch}/16)"
    steps = encoder.get("mae", {}).get("steps", "?")
    return f"MAE, here (ViT-{arch}/16, {steps} steps)"


def condition(params: dict) -> str:
    """The loss ablation's condition: Ours, No Contact / No Hand / No Object, or the weights."""
    weights = {k: params.get(k) for k in PAPER_LAMBDAS}
    if weights == PAPER_LAMBDAS:
        return "Ours"
    off = [k for k, v in weights.items() if v == 0]
    if len(off) == 1 and all(weights[k] == PAPER_LAMBDAS[k] for k in PAPER_LAMBDAS if k not in off):
        return DROPPED[off[0]]
    return ", ".join(f"{k.replace('lambda_', 'λ_')}={v:g}" for k, v in weights.items())


def flatten(params: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for key, value in params.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def changed_params(params: dict, baseline: dict) -> dict[str, Any]:
    """The ``-S key=value`` overrides that turn ``baseline``'s params into ``params``."""
    a, b = flatten(params), flatten(baseline)
    return {k: a.get(k) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def data_hashes(lock: dict) -> dict[str, str]:
    """``path -> md5`` of every data and model output (``data/``, ``models/``), from a ``dvc.lock``."""
    return {out["path"]: out.get("md5", "?") for stage in lock.get("stages", {}).values()
            for out in stage.get("outs", []) if out["path"].startswith(("data/", "models/"))}


# ---------------------------------------------------------------------------------------------
# Markdown


def _paired_cells(stats: dict) -> list[str]:
    """Δ, its 95% interval, the p-value and the verdict of one paired comparison."""
    return [f"{stats['delta']:+.2f}", f"[{stats['ci_low']:+.2f}, {stats['ci_high']:+.2f}]", f"{stats['p_value']:.3g}",
            stats["verdict"]]


def _pooled_cells(stats: dict) -> list[str]:
    """The pooled comparison's cells: the seed-aware test where the revision has it."""
    clustered = stats.get("clustered")
    if clustered is None:
        return _paired_cells(stats)
    return [f"{clustered['delta']:+.2f}", f"[{clustered['ci_low']:+.2f}, {clustered['ci_high']:+.2f}]",
            f"{clustered['p_value']:.3g}", clustered["verdict"]]


def _cell(stats: dict) -> str:
    return f"{stats['mean']:.2f} ± {stats['stderr']:.2f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|",
            *("| " + " | ".join(row) + " |" for row in rows)]


def _task_header(tasks: list[str]) -> list[str]:
    return [t.removesuffix("-v3") for t in tasks] + ["Avg."]


def _success_cells(row: dict, tasks: list[str]) -> list[str]:
    return [_cell(row[t]) for t in tasks] + [_cell(row["average"])]


def _value(value: Any) -> str:
    """A param value as `-S` takes it: lists as JSON, strings bare."""
    return json.dumps(value) if isinstance(value, (list, dict)) or value is None else str(value)


def _override(key: str, value: Any) -> str:
    text = _value(value)
    return f"-S '{key}={text}'" if any(c in text for c in " [],{}") else f"-S {key}={text}"


def _rerun(revision: Revision, baseline: Revision) -> str:
    if revision.rev == "workspace":
        overrides = " ".join(_override(k, v) for k, v in changed_params(revision.params, baseline.params).items())
        return f"dvc exp run {overrides}".rstrip() if overrides else "dvc repro"
    if revision is baseline:
        return f"git checkout {revision.rev[:12]} && dvc repro"
    return f"dvc exp apply {revision.name} && dvc repro"


def _ablation(revisions: list[Revision], vary: set[str], label, title: str, column: str) -> list[str]:
    """Revisions equal in every param but ``vary``, grouped; each group a block of HRP rows."""
    groups: dict[str, list[Revision]] = {}
    for r in revisions:
        key = json.dumps({k: v for k, v in flatten(r.params).items() if k not in vary}, sort_keys=True, default=str)
        groups.setdefault(key, []).append(r)
    rows = []
    for members in groups.values():
        if len({label(r.params) for r in members}) < 2:
            continue
        first = True
        for r in sorted(members, key=lambda r: label(r.params) in ("Ours", SCHEMES["layernorm"])):
            rows.append([initial_representation(r.params) if first else "", label(r.params), r.name,
                         *_success_cells(r.eval["hrp"], r.tasks)])
            first = False
    if not rows:
        return []
    return [f"## {title}", "", *_table(["Initial representation", column, "Experiment", *_task_header(
        revisions[0].tasks)], rows), ""]


def render(revisions: list[Revision], figures: dict[str, str]) -> str:
    """The report's markdown; ``figures`` maps a role (experiments, eval, labels) to a relative path."""
    baseline = revisions[0]
    lines = ["# HRP results", "",
             "Written by the `report` stage (`hrp-pipeline report`) from the files `dvc exp show` reads: "
             "`params.yaml`, `metrics/eval.json`, `metrics/labels_qa.json` and `dvc.lock` of each revision. "
             "MetaWorld success rates of a GMM behaviour-cloning policy on the base encoder (Baseline) and "
             "on it after HRP fine-tuning (+ HRP).", "", STDERR_NOTE, "",
             "## Experiments", ""]
    rows = []
    for r in revisions:
        changes = changed_params(r.params, baseline.params) if r is not baseline else {}
        names = ", ".join([r.name, *r.also])
        shown = ", ".join(f"{k}={_value(v)}" for k, v in changes.items()) or ("(baseline)" if r is baseline
                                                                            else "(none)")
        seeds, episodes = r.params.get("seeds", [0]), r.params.get("sim", {}).get("eval_episodes", "?")
        base, hrp = r.eval["base"]["average"], r.eval["hrp"]["average"]
        pooled = r.paired.get("hrp-base", {}).get("average")
        rows.append([names, shown, f"{len(seeds)} x {episodes}", *(_cell(r.eval[k]["average"]) if k in r.eval
                                                                   else "—" for k in ("proprio", "pose", "random")),
                     _cell(base), _cell(hrp), *(_pooled_cells(pooled) if pooled else
                                                 [f"{hrp['mean'] - base['mean']:+.2f}", "—", "—", "—"])])
    lines += _table(["Experiment", "Params changed vs the baseline", "Seeds x episodes", "No image avg.",
                     "True pose avg.", "Random enc. avg.", "Baseline avg.", "+ HRP avg.", "Δ (HRP − base)", "95% CI", "p",
                     "HRP vs base"], rows)
    lines += ["", PAIRED_NOTE]
    if "experiments" in figures:
        lines += ["", f"![average success per experiment]({figures['experiments']})"]
    lines.append("")
    lines += _ablation(revisions, set(PAPER_LAMBDAS), condition,
                       "Loss ablation (the paper's Table: Loss Ablation Performance Breakdown; + HRP rows)", "Condition")
    lines += _ablation(revisions, {"finetune_scheme"}, lambda p: SCHEMES.get(p.get("finetune_scheme"), "?"),
                       "Fine-tuning ablation (the paper's Table: Fine-Tuning Ablation Breakdown; + HRP rows)",
                       "Finetuning scheme")
    for r in revisions:
        lines += [f"## {', '.join([r.name, *r.also])}", ""]
        rep = initial_representation(r.params)
        order = sorted(r.eval, key=lambda e: list(METHODS).index(e) if e in METHODS else len(METHODS))
        lines += _table(["Initial representation", "Method", *_task_header(r.tasks)],
                        [[rep if i == 0 else "", METHODS.get(enc, enc), *_success_cells(r.eval[enc], r.tasks)]
                         for i, enc in enumerate(order)])
        gap_rows = [[METHODS.get(enc, enc), *(_gap(r.eval[enc][k]) for k in [*r.tasks, "average"])]
                    for enc in order if enc not in ("proprio", "pose") and "gap_closed" in r.eval[enc]["average"]]
        if gap_rows:
            lines += ["", "Share of the gap from no image to the true pose that each row closes, "
                          "(row − no image) / (true pose − no image) (— where the true pose is not above no image):", "",
                      *_table(["Method", *_task_header(r.tasks)], gap_rows)]
        if r.probe:
            lines += ["", "Probe: cross-validated (by episode) R² of a ridge read-out of each position from the "
                          "frozen embedding of the demo frames (`metrics/probe.json`; 1 = exact, 0 = no better than "
                          "the mean):", "",
                      *_table(["Encoder", "Position", *_task_header(r.tasks)],
                              [[name if i == 0 else "", target, *(_r2(r.probe[name].get(k, {}).get(target))
                                                                  for k in [*r.tasks, "average"])]
                               for name in r.probe for i, target in enumerate(PROBE_TARGETS)])]
        for key, paired in r.paired.items():
            first, second = (POLICY_WORDS.get(n, n) for n in key.split("-", 1))
            mcnemar = {t: mcnemar_view(paired[t]) for t in [*r.tasks, "average"]}
            rows = [[t.removesuffix("-v3") if t != "average" else "all tasks", *_paired_cells(mcnemar[t]),
                     f"{mcnemar[t]['only_first']} / {mcnemar[t]['only_second']}", str(mcnemar[t]["n"])]
                    for t in [*r.tasks, "average"]]
            clustered = paired["average"].get("clustered")
            if clustered:
                rows.append(["all tasks, seed-aware", *_pooled_cells(paired["average"]), "—",
                             f"{clustered['clusters']} clusters"])
            lines += ["", f"Paired over (seed, start), {first} − {second} (p: exact McNemar; the seed-aware row: "
                          "sign-flip permutation over (task, seed) clusters):", "",
                      *_table(["Task", f"Δ ({first} − {second})", "95% CI", "p", "Verdict",
                               f"only {first} / only {second}", "pairs"], rows),
                      "", f"In words: {describe(mcnemar['average'], first, second)}"]
        lines += ["", f"HRP: {condition(r.params)} ({', '.join(f'{k}={r.params.get(k)}' for k in PAPER_LAMBDAS)}), "
                      f"{SCHEMES.get(r.params.get('finetune_scheme'), '?')}; seeds {r.params.get('seeds', [0])}.",
                  "", f"Rerun: `{_rerun(r, baseline)}`", ""]
        hashes = data_hashes(r.lock)
        if hashes:
            lines += ["Data and models behind these numbers (md5 from `dvc.lock`, as `dvc` names them):", "",
                      *_table(["Output", "md5"], [[f"`{p}`", f"`{h}`"] for p, h in hashes.items()]), ""]
        lines += ["<details><summary>params.yaml of this row</summary>", "", "```yaml",
                  yaml.safe_dump(r.params, sort_keys=False).rstrip(), "```", "", "</details>", ""]
    if "eval" in figures:
        lines += ["## Per task, this run", "", f"![success per task]({figures['eval']})", ""]
    lines += ["## Label quality (extract, vs the synthetic ground truth where there is one)", ""]
    qa_rows = [[", ".join([r.name, *r.also]), *(_qa(r.labels_qa.get(k)) for k in QA_KEYS)] for r in revisions]
    lines += _table(["Revision", "wrist error / frame width (median)", "object box IoU (median)",
                     "contact error / frame width (median)", "homography error px (median)", "samples"], qa_rows)
    if "labels" in figures:
        lines += ["", f"![labels drawn on sample frames, this run]({figures['labels']})",
                  "", "Yellow: the 5 contact GMM means; red: the future wrist; blue: the active-object box."]
    return "\n".join(lines) + "\n"


def _gap(cell: dict) -> str:
    return "—" if cell.get("gap_closed") is None else f"{cell['gap_closed']:+.2f}"


def _r2(value: float | None) -> str:
    return "—" if value is None else f"{value:+.2f}"


def _qa(value: Any) -> str:
    if value is None:
        return "—"
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def experiments_chart(revisions: list[Revision], path: Path) -> None:
    """Average success ± standard error per revision, Baseline vs + HRP side by side."""
    from hrp_pipeline.evaluation import success_bars

    success_bars([r.name for r in revisions],
                 {METHODS[e]: [r.eval[e]["average"] for r in revisions] for e in ("base", "hrp")}, path,
                 ylabel="average success", title="MetaWorld average success per experiment, mean ± standard error",
                 figsize=(max(4.0, 1.4 * len(revisions) + 2), 3.6), width=0.38, dpi=110)


def run_report(root: Path, out: Path, labels_dir: Path | None = None, clips_dir: Path | None = None,
               eval_chart: Path | None = None) -> list[Revision]:
    """Collect the revisions, draw the figures next to ``out`` and write the markdown."""
    from hrp_pipeline.viz import label_sheet, write_png

    revisions = collect_revisions(root)
    if not revisions:
        raise FileNotFoundError(f"no metrics/eval.json in {root} or its git history (run `dvc repro` first)")
    out = Path(out)
    if out.is_dir():
        raise IsADirectoryError(f"--out {out} is a folder; the report is a markdown file (e.g. reports/results.md)")
    # Every input read before the first file is written: a bad one leaves nothing half-made.
    sheet = label_sheet(labels_dir, clips_dir, n=8, columns=4) if labels_dir is not None and clips_dir is not None \
        else None
    out.parent.mkdir(parents=True, exist_ok=True)
    figures = {"experiments": f"{out.stem}-experiments.png"}
    experiments_chart(revisions, out.parent / figures["experiments"])
    if eval_chart is not None and Path(eval_chart).exists():
        figures["eval"] = os.path.relpath(eval_chart, out.parent)
    if sheet is not None:
        figures["labels"] = f"{out.stem}-labels.png"
        write_png(sheet, out.parent / figures["labels"])
    text = render(revisions, figures)
    atomic.replace_atomically(out, lambda tmp: tmp.write_text(text))
    return revisions
