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
    episodes: Annotated[Path | None, typer.Option(
        help="Recompute the success table and the paired tests from these per-rollout rows (evaluate's "
             "metrics/eval_episodes.json, or a study's kept copy) instead of reading --metrics and --paired.")] = None,
    compare: Annotated[list[str] | None, typer.Option(
        help="With --episodes: also compare two rows, FIRST:SECOND (e.g. base:random, or a screened encoder's "
             "rows kept beside a study's: docs/experiments.md); repeat for several.")] = None,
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
    if pairs_asked and episodes is None:
        typer.secho("error: --compare needs --episodes (the comparisons are recomputed from the rows)",
                    fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    source = episodes if episodes is not None else metrics
    if not source.exists():
        typer.secho(f"error: {source} does not exist (run `dvc repro` first)", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    with user_errors(ValueError):
        if episodes is not None:
            table, pairs = tables_from_episodes(read_json(episodes, list), pairs_asked)
        else:
            table = read_json(metrics)
            pairs = read_json(paired, allow_empty=True) if paired.exists() else {}
        tasks = [k for k in next(iter(table.values())) if k != "average"]
        n = next(iter(table.values()))[tasks[0]]["n"]
        probes = read_json(probe, allow_empty=True) if probe.exists() else {}
    typer.echo(f"MetaWorld success rate, mean ± standard error over {n} rollouts (seeds x episodes) per task:")
    typer.echo(format_table(table, tasks))
    if pairs:
        typer.echo("Paired over (seed, start) pairs (exact McNemar, Newcombe 95% interval), then the seed-aware test:")
        typer.echo(format_paired(pairs, tasks, plan_episodes))
    if probes:
        typer.echo("Probe: R^2 of a ridge read-out of each position from the frozen embedding, on held-out episodes:")
        typer.echo(format_probe(probes, tasks))


def _pair(text: str) -> tuple[str, str]:
    """``FIRST:SECOND`` of ``--compare`` as two row names."""
    first, colon, second = text.partition(":")
    if not (colon and first and second and ":" not in second) or "-" in text:
        typer.secho(f"error: --compare {text!r}: expected FIRST:SECOND, two row names without '-' (e.g. base:random)",
                    fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    return first, second
