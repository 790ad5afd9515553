"""The ``evaluate`` stage: success rates of every (encoder, task, seed) policy, the paper's measure.

The rollouts are :mod:`hrp_pipeline.rollouts`' (every policy of a seed, base, HRP and the
reference rows of ``sim.references``, from the same starts; a per-job cache). A cell pools its
seeds x episodes rollouts: mean success and the standard error of that mean (sample std /
sqrt(n), n = seeds x episodes), so the error covers both the policy's seed and the episode's
start. Outputs: ``metrics/eval.json`` laid out like the paper's tables,
``{encoder: {task: {"mean", "stderr", "n"}, "average": {"mean", "stderr", "n"}}}`` (the average
pools every task's rollouts); per-episode rows for ``dvc plots``; a bar chart (base vs HRP per
task, with standard errors, like the paper's Fig. 5); and a short rollout GIF per task. The
paired comparisons (:data:`COMPARISONS`: HRP minus base, and base against the controls) over
(seed, start) pairs per task and pooled (exact McNemar test, Newcombe interval, and the pooled
seed-aware test: :mod:`hrp_pipeline.sim.paired`) go to ``metrics/eval_paired.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hrp_pipeline import atomic
from hrp_pipeline.rollouts import RolloutCache, episode_rows, evaluate_rows, write_gif
from hrp_pipeline.sim.config import SimConfig


#: The comparisons evaluate makes where both rows exist: the method against its base, and what
#: the image adds against the controls (no image; a random-init encoder).
COMPARISONS = (("hrp", "base"), ("base", "proprio"), ("base", "random"), ("hrp", "proprio"))


def paired_table(rows: list[dict], tasks: list[str], first: str = "hrp", second: str = "base") -> dict:
    """``first`` minus ``second`` per task and pooled over tasks, over (seed, start) pairs:
    :func:`hrp_pipeline.sim.paired.paired_difference` (exact McNemar, Newcombe interval); the
    pooled cell also holds ``clustered``, the seed-aware test over (task, seed) clusters
    (:func:`hrp_pipeline.sim.paired.cluster_test`), whose verdict is the pooled verdict."""
    from hrp_pipeline.sim.paired import cluster_test, paired_difference

    def outcomes(name: str, task: str) -> dict[tuple[int, int], bool]:
        return {(r["seed"], start): s for r in rows if r["encoder"] == name and r["task"] == task
                for start, s in zip(r["seeds"], r["successes"])}

    table, pooled_a, pooled_b, clusters = {}, [], [], []
    for task in tasks:
        a, b = outcomes(first, task), outcomes(second, task)
        if set(a) != set(b):
            raise ValueError(f"{first} and {second} were not evaluated from the same starts on {task}")
        keys = sorted(a)
        table[task] = paired_difference([a[k] for k in keys], [b[k] for k in keys])
        pooled_a += [a[k] for k in keys]
        pooled_b += [b[k] for k in keys]
        for seed in sorted({k[0] for k in keys}):
            mine = [k for k in keys if k[0] == seed]
            clusters.append(([a[k] for k in mine], [b[k] for k in mine]))
    table["average"] = paired_difference(pooled_a, pooled_b)
    table["average"]["clustered"] = cluster_test(clusters)
    table["average"]["mcnemar_verdict"] = table["average"]["verdict"]
    table["average"]["verdict"] = table["average"]["clustered"]["verdict"]
    return {f"{first}-{second}": table}


def paired_tables(rows: list[dict], tasks: list[str], extra: tuple[tuple[str, str], ...] = ()) -> dict:
    """:func:`paired_table` for every pair of :data:`COMPARISONS` whose two rows were evaluated,
    then for each ``(first, second)`` of ``extra`` (both rows must be there)."""
    names = {r["encoder"] for r in rows}
    for pair in extra:
        missing = [name for name in pair if name not in names]
        if missing:
            raise ValueError(f"cannot compare {pair[0]} with {pair[1]}: no rows of {', '.join(missing)} "
                             f"(the rows hold {', '.join(sorted(names))})")
    out: dict = {}
    for first, second in (*COMPARISONS, *extra):
        if {first, second} <= names and f"{first}-{second}" not in out:
            out.update(paired_table(rows, tasks, first, second))
    return out


def format_paired(paired: dict, tasks: list[str], plan_episodes: int | None = None) -> str:
    """The paired differences as lines of text: per comparison, one line per task (exact McNemar
    over these policies' pairs), the pooled one, and the pooled seed-aware test with the clusters
    that power 0.8 for a 0.05 difference would take, each of this run's episodes per cluster or
    of ``plan_episodes``."""
    from hrp_pipeline.sim.paired import POLICY_WORDS, describe, describe_clustered, mcnemar_view

    lines = []
    for key, table in paired.items():
        first, second = key.split("-", 1)
        words = POLICY_WORDS.get(first, first), POLICY_WORDS.get(second, second)
        lines.append(f"{words[0]} minus {words[1]}:")
        for task in [*tasks, "average"]:
            label = "all tasks" if task == "average" else task.removesuffix("-v3")
            lines.append(f"{label:>22}: {describe(mcnemar_view(table[task]), *words)}")
        if "clustered" in table["average"]:
            clustered = table["average"]["clustered"]
            episodes = plan_episodes or round(table["average"]["n"] / clustered["clusters"])
            lines.append(f"{'seed-aware':>22}: {describe_clustered(clustered, *words, episodes=episodes)}")
    return "\n".join(lines)


def eval_table(rows: list[dict], encoders: list[str], tasks: list[str]) -> dict:
    """The paper's layout; each cell pools its rows' (seeds') episodes, the average every task's."""
    from hrp_pipeline.sim.evaluate import success_stats

    table = {}
    for encoder in encoders:
        table[encoder] = {}
        everything = []
        for task in tasks:
            successes = [s for r in rows if r["encoder"] == encoder and r["task"] == task for s in r["successes"]]
            table[encoder][task] = success_stats(successes)
            everything += successes
        table[encoder]["average"] = success_stats(everything)
    return table


#: The floor and the ceiling of every run: no image at all, and the true object and goal pose.
FLOOR, CEILING = "proprio", "pose"


def add_gap_closed(table: dict) -> dict:
    """Give every cell of ``table`` its ``gap_closed``: ``(mean - floor) / (ceiling - floor)``,
    the share of the way from the no-image floor to the true-pose ceiling that a policy goes
    (0: sees nothing useful, 1: as good as knowing the pose; ``None`` where the ceiling is not above
    the floor: nothing to close). Without both reference rows the table is returned as it is."""
    if not {FLOOR, CEILING} <= set(table):
        return table
    for row in table.values():
        for key, cell in row.items():
            floor, ceiling = table[FLOOR][key]["mean"], table[CEILING][key]["mean"]
            cell["gap_closed"] = round((cell["mean"] - floor) / (ceiling - floor), 4) if ceiling > floor else None
    return table


#: The tasks a blind policy cannot solve from the demos (no image reached at most 0.25 on each in
#: the study), where a representation can show: the summary line pools them.
IMAGE_TASKS = ("assembly-v3", "bin-picking-v3", "hammer-v3")


def pooled_over(row: dict, tasks: list[str]) -> dict:
    """One row's success pooled over ``tasks`` from its cells (each a mean over its own n):
    ``{"mean", "stderr", "n"}`` as :func:`~hrp_pipeline.sim.evaluate.success_stats` gives for the
    pooled rollouts."""
    n = sum(row[t]["n"] for t in tasks)
    successes = sum(row[t]["mean"] * row[t]["n"] for t in tasks)
    mean = successes / n if n else 0.0
    stderr = (mean * (1 - mean) * n / (n - 1)) ** 0.5 / n ** 0.5 if n > 1 else 0.0
    return {"mean": mean, "stderr": stderr, "n": n}


def format_table(table: dict, tasks: list[str]) -> str:
    """The success table as text; with the floor and ceiling rows, a second block gives each
    row's share of the gap closed (:func:`add_gap_closed`)."""
    short = [t.removesuffix("-v3") for t in tasks]
    width = max(12, *(len(s) for s in short))
    header = "  ".join(f"{s:>{width}}" for s in short) + f"  {'average':>{width}}"
    lines = ["encoder  " + header]
    for encoder, row in table.items():
        cells = [f"{row[t]['mean']:.2f} ± {row[t]['stderr']:.2f}" for t in tasks]
        cells.append(f"{row['average']['mean']:.2f} ± {row['average']['stderr']:.2f}")
        lines.append(f"{encoder:<8} " + "  ".join(f"{c:>{width}}" for c in cells))
    if any("gap_closed" in cell for row in table.values() for cell in row.values()):
        lines.append(f"share of the gap closed, (row - {FLOOR}) / ({CEILING} - {FLOOR}):")
        for encoder, row in table.items():
            if encoder in (FLOOR, CEILING):
                continue
            cells = ["-" if row[k].get("gap_closed") is None else f"{row[k]['gap_closed']:+.2f}"
                     for k in [*tasks, "average"]]
            lines.append(f"{encoder:<8} " + "  ".join(f"{c:>{width}}" for c in cells))
    image_tasks = [t for t in IMAGE_TASKS if t in tasks]
    if len(image_tasks) > 1:
        pooled = {name: pooled_over(row, image_tasks) for name, row in table.items()}
        cells = [f"{name} {p['mean']:.2f} ± {p['stderr']:.2f}" for name, p in pooled.items()]
        lines.append(f"pooled over the tasks that need the image ({', '.join(t.removesuffix('-v3') for t in image_tasks)}): "
                     + ", ".join(cells))
        if {FLOOR, CEILING} <= set(pooled) and pooled[CEILING]["mean"] > pooled[FLOOR]["mean"]:
            floor, ceiling = pooled[FLOOR]["mean"], pooled[CEILING]["mean"]
            lines.append("  gap closed there: " + ", ".join(
                f"{name} {(p['mean'] - floor) / (ceiling - floor):+.2f}" for name, p in pooled.items()
                if name not in (FLOOR, CEILING)))
    return "\n".join(lines)


def success_bars(labels: list[str], series: dict[str, list[dict]], path: Path, *, ylabel: str, title: str,
                 figsize: tuple[float, float], width: float, dpi: int) -> None:
    """Grouped bars of success ``{"mean", "stderr"}`` per label, one colour per series, with
    standard-error bars (the evaluate chart and the report's experiments chart)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=figsize)
    for i, (name, stats) in enumerate(series.items()):
        ax.bar(x + (i - (len(series) - 1) / 2) * width, [s["mean"] for s in stats], width,
               yerr=[s["stderr"] for s in stats], capsize=3, label=name)
    ax.set_xticks(x, labels, rotation=15)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def bar_chart(table: dict, tasks: list[str], path: Path) -> None:
    """Every row (base, HRP, the references) per task and on average, like the paper's Fig. 5."""
    labels = [t.removesuffix("-v3") for t in tasks] + ["average"]
    keys = [*tasks, "average"]
    success_bars(labels, {encoder: [row[k] for k in keys] for encoder, row in table.items()}, path,
                 ylabel="success rate", title="MetaWorld success, mean ± standard error",
                 figsize=(1.6 * len(labels) + 2, 3.6), width=0.8 / max(1, len(table)), dpi=120)


def rows_from_episodes(episodes: list[dict]) -> list[dict]:
    """:func:`episode_rows` inverted: the per-(encoder, task, seed) rows the tables are made from."""
    grouped: dict[tuple, dict] = {}
    for e in episodes:  # in the file's order, which is evaluate's (encoders, then tasks, seeds, episodes)
        key = (e["encoder"], f"{e['task']}-v3", e["policy_seed"])
        row = grouped.setdefault(key, {"encoder": key[0], "task": key[1], "seed": key[2], "successes": [],
                                       "steps": [], "seeds": []})
        row["successes"].append(bool(e["success"]))
        row["steps"].append(e["steps"])
        row["seeds"].append(e["start_seed"])
    return list(grouped.values())


def tables_from_episodes(episodes: list[dict], extra: tuple[tuple[str, str], ...] = ()) -> tuple[dict, dict]:
    """The success table and the paired tables, recomputed from the per-rollout rows alone
    (what evaluate writes to metrics/eval.json and metrics/eval_paired.json), with the comparisons
    of ``extra`` too (:func:`paired_tables`)."""
    rows = rows_from_episodes(episodes)
    return tables(rows, list(dict.fromkeys(r["encoder"] for r in rows)), list(dict.fromkeys(r["task"] for r in rows)),
                  extra)


def tables(rows: list[dict], encoders: list[str], tasks: list[str],
           extra: tuple[tuple[str, str], ...] = ()) -> tuple[dict, dict]:
    """The success table (with the gap closed) and the paired tables of evaluated rows."""
    return add_gap_closed(eval_table(rows, encoders, tasks)), paired_tables(rows, tasks, extra)


def run_evaluate(config: SimConfig, seeds: tuple[int, ...], encoders: dict[str, Path], policies_root: Path,
                 metrics_path: Path, plot_rows_path: Path, chart_path: Path, gif_dir: Path,
                 paired_path: Path | None = None, cache: RolloutCache | None = None) -> tuple[dict, dict]:
    """Evaluate every (encoder, task, seed) policy, and the reference policies of
    ``config.references``, in worker processes (jobs found in ``cache`` are not rolled out
    again); write the metrics and pictures. Returns the success table and the paired tables."""
    tasks = list(config.tasks)
    names = list(encoders)
    everything: dict[str, Path | None] = {**encoders, **{r: None for r in config.references}}
    rows = evaluate_rows(config, seeds, everything, policies_root, record=names[-1], cache=cache)
    table, paired = tables(rows, list(everything), tasks)
    # Each file whole or not at all: a killed evaluate leaves the previous metrics.
    atomic.write_json(metrics_path, table)
    if paired_path is not None:
        atomic.write_json(paired_path, paired)
    atomic.write_json(plot_rows_path, episode_rows(rows), indent=1)
    bar_chart(table, tasks, Path(chart_path))
    for r in rows:
        if r["frames"]:
            write_gif(r["frames"], Path(gif_dir) / f"{r['task']}-{r['encoder']}.gif")
    return table, paired
