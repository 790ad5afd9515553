"""The ``evaluate`` stage: success rates of every (encoder, task, seed) policy, the paper's measure.

Each policy seed (params ``seeds``) is rolled out ``sim.eval_episodes`` times from its own starts;
a cell pools its seeds x episodes rollouts: mean success and the standard error of that mean
(sample std / sqrt(n), n = seeds x episodes), so the error covers both the policy's seed and the
episode's start. Outputs: ``metrics/eval.json`` laid out like the paper's tables,
``{encoder: {task: {"mean", "stderr", "n"}, "average": {"mean", "stderr", "n"}}}`` (the average
pools every task's rollouts); per-episode rows for ``dvc plots``; a bar chart (base vs HRP per
task, with standard errors, like the paper's Fig. 5); and a short rollout GIF per task.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hrp_pipeline.parallel import map_in_workers
from hrp_pipeline.sim.config import SimConfig


@dataclass(frozen=True)
class EvalJob:
    encoder: str
    task: str
    seed: int
    policy_dir: str
    encoder_dir: str
    record: bool


def _run_job(job: EvalJob) -> dict:
    import hrp_pipeline  # noqa: F401  (headless GL before mujoco)
    from hrp_pipeline.policy.train import load_policy
    from hrp_pipeline.sim.evaluate import evaluate

    config = _WORKER["config"]
    policy = load_policy(Path(job.policy_dir), Path(job.encoder_dir))
    results = evaluate(job.task, policy, config.eval_episodes, config.seed, config.image_size, config.camera,
                       record_first=job.record, stream=job.seed)
    return {"encoder": job.encoder, "task": job.task, "seed": job.seed, "successes": [r.success for r in results],
            "steps": [r.steps for r in results], "seeds": [r.seed for r in results],
            "frames": results[0].frames if job.record else []}


_WORKER: dict = {}


def _init(config: SimConfig) -> None:
    import os

    # Mesa's software rasteriser starts a thread per core by default; the pool already uses them.
    os.environ.setdefault("LP_NUM_THREADS", "1")
    _WORKER["config"] = config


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


def format_table(table: dict, tasks: list[str]) -> str:
    short = [t.removesuffix("-v3") for t in tasks]
    width = max(12, *(len(s) for s in short))
    lines = ["encoder  " + "  ".join(f"{s:>{width}}" for s in short) + f"  {'average':>{width}}"]
    for encoder, row in table.items():
        cells = [f"{row[t]['mean']:.2f} ± {row[t]['stderr']:.2f}" for t in tasks]
        cells.append(f"{row['average']['mean']:.2f} ± {row['average']['stderr']:.2f}")
        lines.append(f"{encoder:<8} " + "  ".join(f"{c:>{width}}" for c in cells))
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
    """Base vs HRP per task and on average (the paper's Fig. 5)."""
    labels = [t.removesuffix("-v3") for t in tasks] + ["average"]
    keys = [*tasks, "average"]
    success_bars(labels, {encoder: [row[k] for k in keys] for encoder, row in table.items()}, path,
                 ylabel="success rate", title="MetaWorld success, mean ± standard error",
                 figsize=(1.6 * len(labels) + 2, 3.6), width=0.8 / max(1, len(table)), dpi=120)


def write_gif(frames: list[np.ndarray], path: Path, every: int = 4, fps: int = 15) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames[::every]] or [Image.fromarray(frames[-1])]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


def policy_dir(policies_root: Path, encoder: str, task: str, seed: int) -> Path:
    """Where ``train_policy`` writes the policy of (encoder, task, seed) (dvc.yaml's matrix)."""
    return Path(policies_root) / encoder / task / f"seed-{seed}"


def run_evaluate(config: SimConfig, seeds: tuple[int, ...], encoders: dict[str, Path], policies_root: Path,
                 metrics_path: Path, plot_rows_path: Path, chart_path: Path, gif_dir: Path) -> dict:
    """Evaluate every (encoder, task, seed) policy in worker processes; write the metrics and pictures."""
    tasks = list(config.tasks)
    names = list(encoders)
    missing = [str(policy_dir(policies_root, n, t, s)) for n in names for t in tasks for s in seeds
               if not policy_dir(policies_root, n, t, s).is_dir()]
    if missing:
        raise FileNotFoundError(f"no trained policy in {', '.join(missing)} (run the train_policy stages)")
    jobs = [EvalJob(name, task, seed, str(policy_dir(policies_root, name, task, seed)), str(encoders[name]),
                    record=(name == names[-1] and seed == seeds[0]))
            for task in tasks for seed in seeds for name in names]
    rows = list(map_in_workers(_run_job, jobs, config.workers, "evaluate: policy rollouts", _init, (config,)))
    table = eval_table(rows, names, tasks)
    metrics_path = Path(metrics_path)
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    metrics_path.write_text(json.dumps(table, indent=2) + "\n")
    plot_rows = [{"encoder": r["encoder"], "task": r["task"].removesuffix("-v3"), "policy_seed": r["seed"],
                  "episode": i, "start_seed": start, "success": int(s), "steps": steps}
                 for r in rows for i, (s, steps, start) in enumerate(zip(r["successes"], r["steps"], r["seeds"]))]
    Path(plot_rows_path).parent.mkdir(parents=True, exist_ok=True)
    Path(plot_rows_path).write_text(json.dumps(plot_rows, indent=1) + "\n")
    bar_chart(table, tasks, Path(chart_path))
    for r in rows:
        if r["frames"]:
            write_gif(r["frames"], Path(gif_dir) / f"{r['task']}-{r['encoder']}.gif")
    return table
