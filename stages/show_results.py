"""``hrp-pipeline show-results``: the base-vs-HRP success table from metrics/eval.json."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def main(
    metrics: Annotated[Path, typer.Option(help="The evaluate stage's success table.")] = Path("metrics/eval.json"),
) -> None:
    """Print success rates per encoder and task, mean ± standard error, like the paper's tables."""
    from hrp_pipeline.evaluation import format_table

    if not metrics.exists():
        typer.secho(f"error: {metrics} does not exist (run `dvc repro` first)", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    table = json.loads(metrics.read_text())
    tasks = [k for k in next(iter(table.values())) if k != "average"]
    n = next(iter(table.values()))[tasks[0]]["n"]
    typer.echo(f"MetaWorld success rate, mean ± standard error over {n} rollouts (seeds x episodes) per task:")
    typer.echo(format_table(table, tasks))
