"""``hrp-pipeline show-results``: the base-vs-HRP success table from metrics/eval.json."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def main(
    metrics: Annotated[Path, typer.Option(help="The evaluate stage's success table.")] = Path("metrics/eval.json"),
    paired: Annotated[Path, typer.Option(help="The evaluate stage's paired test (HRP minus base).")] = Path(
        "metrics/eval_paired.json"),
) -> None:
    """Print success rates per encoder and task, mean ± standard error, and the paired HRP-minus-base test."""
    from hrp_pipeline.evaluation import format_paired, format_table

    if not metrics.exists():
        typer.secho(f"error: {metrics} does not exist (run `dvc repro` first)", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    table = json.loads(metrics.read_text())
    tasks = [k for k in next(iter(table.values())) if k != "average"]
    n = next(iter(table.values()))[tasks[0]]["n"]
    typer.echo(f"MetaWorld success rate, mean ± standard error over {n} rollouts (seeds x episodes) per task:")
    typer.echo(format_table(table, tasks))
    if paired.exists() and (pairs := json.loads(paired.read_text())):
        typer.echo("Paired over (seed, start) pairs, HRP minus base (exact McNemar test, Newcombe 95% interval):")
        typer.echo(format_paired(pairs, tasks))
