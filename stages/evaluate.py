"""``hrp-pipeline evaluate``: success rates of every policy, base vs HRP, like the paper's tables."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import ROLLOUTS_DIR
from stages.common import ParamsOption, stage_params, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    encoder: Annotated[list[str], typer.Option(help="An encoder's policy set to table; repeat (default base, hrp). "
                                                    "The reference sets of sim.references follow.")] = [
        "base", "hrp"],  # noqa: B006
    rollouts: Annotated[Path, typer.Option(help="Folder of the rollouts stages' <name> folders.")] = ROLLOUTS_DIR,
    metrics: Annotated[Path, typer.Option(help="The success table (JSON).")] = Path("metrics/eval.json"),
    plot_rows: Annotated[Path, typer.Option(help="Per-episode rows for dvc plots.")] = Path("metrics/eval_episodes.json"),
    paired: Annotated[Path, typer.Option(help="The paired tests over (seed, start) pairs (JSON).")] = Path(
        "metrics/eval_paired.json"),
    chart: Annotated[Path, typer.Option(help="Bar chart PNG.")] = Path("reports/eval.png"),
    gifs: Annotated[Path, typer.Option(help="Folder for the rollouts' GIFs (<task>-<name>.gif).")] = Path(
        "reports/rollouts"),
) -> None:
    """Table the rollouts of every (encoder, task, seed) policy and of the reference policies
    (sim.references); print the table and the paired tests (HRP minus base, and the controls)."""
    from hrp_pipeline.config import ConfigError
    from hrp_pipeline.evaluation import format_paired, format_table, run_evaluate
    from hrp_pipeline.sim.config import SimConfig

    with user_errors():
        values = stage_params(params)
        config, seeds = SimConfig.from_params(values), values.top.seeds
        if len(set(encoder)) != len(encoder):
            raise ConfigError(f"--encoder: a name is given twice ({', '.join(encoder)})")
        table, pairs = run_evaluate(config, seeds, list(encoder), rollouts, metrics, plot_rows, chart, gifs, paired)
    typer.echo(f"MetaWorld success rate, mean ± standard error over {len(seeds)} seed(s) x "
               f"{config.eval_episodes} episodes:")
    typer.echo(format_table(table, list(config.tasks)))
    if pairs:
        typer.echo("Paired over (seed, start): exact McNemar per task and pooled, then the seed-aware test:")
        typer.echo(format_paired(pairs, list(config.tasks)))
