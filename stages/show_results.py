"""``hrp-pipeline show-results``: the base-vs-HRP success table from metrics/eval.json, and the probe."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def main(
    metrics: Annotated[Path, typer.Option(help="The evaluate stage's success table.")] = Path("metrics/eval.json"),
    paired: Annotated[Path, typer.Option(help="The evaluate stage's paired test (HRP minus base).")] = Path(
        "metrics/eval_paired.json"),
    probe: Annotated[Path, typer.Option(help="The probe stage's R^2 table.")] = Path("metrics/probe.json"),
    episodes: Annotated[list[Path] | None, typer.Option(
        help="Recompute the success table and the paired tests from these per-rollout rows (evaluate's "
             "metrics/eval_episodes.json, or a study's kept copy) instead of reading --metrics and --paired; "
             "repeat to pool the rows of several runs of the same tasks and encoders (e.g. a study and the seeds "
             "that extend it, with --tasks for the tasks both hold).")] = None,
    compare: Annotated[list[str] | None, typer.Option(
        help="With --episodes: also compare two rows, FIRST:SECOND (e.g. base:random, or a screened encoder's "
             "rows kept beside a study's: docs/experiments.md); repeat for several.")] = None,
    tasks_kept: Annotated[list[str] | None, typer.Option(
        "--tasks", help="With --episodes: only these tasks' rows, so that every pooled test is over them (e.g. "
                        "--tasks assembly --tasks bin-picking --tasks hammer, the tasks a blind policy cannot "
                        "solve); repeat for several.")] = None,
    plan_episodes: Annotated[int | None, typer.Option(
        min=1, help="For planning: give the (task, seed) clusters that power 0.8 for a 0.05 difference would "
                    "take at this many episodes per policy seed (default: the run's own), from these "
                    "comparisons' spread between and within seeds.")] = None,
) -> None:
    """Print success rates per encoder and task, mean ± standard error, the share of the gap from no
    image to the true pose each row closes, the paired HRP-minus-base test and the probe's R^2."""
    from hrp_pipeline.evaluation import format_paired, format_table, tables_from_episodes
    from hrp_pipeline.contract import read_json
    from hrp_pipeline.probe import format_probe
    from stages.common import user_errors

    pairs_asked = tuple(_pair(text) for text in compare or [])
    for given, flag in ((pairs_asked, "--compare"), (tasks_kept, "--tasks")):
        if given and episodes is None:
            typer.secho(f"error: {flag} needs --episodes (the tables and tests are recomputed from the rows)",
                        fg=typer.colors.RED, err=True)
            raise typer.Exit(1)
    for source in episodes or [metrics]:
        if not source.exists():
            typer.secho(f"error: {source} does not exist (run `dvc repro` first)", fg=typer.colors.RED, err=True)
            raise typer.Exit(1)
    with user_errors(ValueError):
        if episodes:
            table, pairs = tables_from_episodes(_pooled_rows(episodes, tasks_kept), pairs_asked)
            differing = _params_that_differ(episodes)
            if differing:
                typer.secho(f"note: the pooled runs' params.yaml differ in {', '.join(differing)} (beyond seeds and "
                            "sim.tasks): each table row pools runs of other settings", fg=typer.colors.YELLOW, err=True)
        else:
            table = read_json(metrics)
            pairs = read_json(paired, allow_empty=True) if paired.exists() else {}
        tasks = [k for k in next(iter(table.values())) if k != "average"]
        n = next(iter(table.values()))[tasks[0]]["n"]
        probes = read_json(probe, allow_empty=True) if probe.exists() else {}
        probe_text = format_probe(probes, tasks) if probes else ""
    typer.echo(f"MetaWorld success rate, mean ± standard error over {n} rollouts (seeds x episodes) per task:")
    typer.echo(format_table(table, tasks))
    if pairs:
        typer.echo("Paired over (seed, start) pairs (exact McNemar, Newcombe 95% interval), then the seed-aware test:")
        typer.echo(format_paired(pairs, tasks, plan_episodes))
    if probe_text:
        typer.echo("Probe: R^2 of a ridge read-out of each position from the frozen embedding, on held-out episodes:")
        typer.echo(probe_text)


def _pair(text: str) -> tuple[str, str]:
    """``FIRST:SECOND`` of ``--compare`` as two row names."""
    first, colon, second = text.partition(":")
    if not (colon and first and second and ":" not in second) or "-" in text:
        typer.secho(f"error: --compare {text!r}: expected FIRST:SECOND, two row names without '-' (e.g. base:random)",
                    fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    return first, second


def _pooled_rows(paths: list[Path], tasks: list[str] | None) -> list[dict]:
    """The rows of every file in ``paths`` (of ``tasks`` only, where given). Pooled files must hold
    the same tasks and encoders, so that every row of the tables pools the same runs; a rollout
    (encoder, task, policy seed, episode) in two of them is refused, since pooling would count it twice."""
    from hrp_pipeline.contract import read_json

    rows, seen, held = [], {}, {}
    for path in paths:
        kept = [row for row in read_json(path, list) if isinstance(row, dict)]
        if tasks:
            kept = _rows_of(kept, tasks, str(path))
        held[path] = ({row.get("task") for row in kept}, {row.get("encoder") for row in kept})
        for row in kept:
            key = tuple(row.get(k) for k in ("encoder", "task", "policy_seed", "episode"))
            if key in seen and seen[key] == path:
                raise ValueError(f"{path} holds the rollout {key} twice (or was given twice)")
            if key in seen:
                raise ValueError(f"{path} and {seen[key]} both hold the rollout {key} (encoder, task, policy seed, "
                                 "episode): pool runs of other seeds only")
            seen[key] = path
        rows.extend(kept)
    first = paths[0]
    for path, (task_set, encoder_set) in held.items():
        for what, mine, theirs in (("tasks", task_set, held[first][0]), ("encoders", encoder_set, held[first][1])):
            if mine != theirs:
                common = sorted(mine & theirs - {None})
                hint = (f"; add --tasks for the tasks both hold ({' '.join(f'--tasks {t}' for t in common)})"
                        if what == "tasks" and common else "")
                raise ValueError(f"{path} holds the {what} {', '.join(sorted(mine - {None}))} but {first} "
                                 f"{', '.join(sorted(theirs - {None}))}: pooled runs must hold the same {what}{hint}")
    return rows


def _params_that_differ(paths: list[Path]) -> list[str]:
    """The params (flattened keys) in which the ``params.yaml`` files beside pooled ``paths`` differ,
    other than ``seeds`` and ``sim.tasks`` (what pooling runs of other seeds and tasks varies); a
    file without a ``params.yaml`` beside it (a run's own metrics/) is not compared."""
    import yaml

    from hrp_pipeline.report import flatten

    if len(paths) < 2:
        return []
    kept = [flatten(yaml.safe_load(p.read_text()) or {}) for p in (path.parent / "params.yaml" for path in paths)
            if p.is_file()]
    keys = set().union(*kept) - {"seeds", "sim.tasks"}
    return sorted(k for k in keys if len({repr(params.get(k)) for params in kept}) > 1)


def _rows_of(rows: list[dict], tasks: list[str], source: str) -> list[dict]:
    """The rows of ``tasks`` (named as in the rows or as in ``sim.tasks``, e.g. ``hammer`` or ``hammer-v3``)."""
    wanted = {task.removesuffix("-v3") for task in tasks}
    have = sorted({row.get("task") for row in rows} - {None})
    missing = sorted(wanted - set(have))
    if missing:
        raise ValueError(f"--tasks {', '.join(missing)}: {source} has no rows of that task (its tasks: {', '.join(have)})")
    return [row for row in rows if row.get("task") in wanted]
