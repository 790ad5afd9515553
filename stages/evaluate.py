"""``hrp-pipeline evaluate``: success rates of every policy, base vs HRP, like the paper's tables."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import ParamsOption, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    encoder: Annotated[list[str], typer.Option(help="name=path of an encoder; repeat (default base, hrp).")] = [
        "base=models/base", "hrp=models/hrp"],  # noqa: B006
    policies: Annotated[Path, typer.Option(help="Folder of <encoder>/<task> policies.")] = Path("models/policies"),
    metrics: Annotated[Path, typer.Option(help="The success table (JSON).")] = Path("metrics/eval.json"),
    plot_rows: Annotated[Path, typer.Option(help="Per-episode rows for dvc plots.")] = Path("metrics/eval_episodes.json"),
    chart: Annotated[Path, typer.Option(help="Bar chart PNG.")] = Path("reports/eval.png"),
    gifs: Annotated[Path, typer.Option(help="Folder for one rollout GIF per task.")] = Path("reports/rollouts"),
) -> None:
    """Roll out every (encoder, task) policy sim.eval_episodes times at fixed seeds; print the table."""
    from hrp_pipeline.config import load_params
    from hrp_pipeline.evaluation import format_table, run_evaluate
    from hrp_pipeline.sim.config import SimConfig

    with user_errors():
        config = SimConfig.from_params(load_params(params))
        encoders = dict(item.split("=", 1) for item in encoder)
        table = run_evaluate(config, {k: Path(v) for k, v in encoders.items()}, policies, metrics, plot_rows,
                             chart, gifs)
    typer.echo("MetaWorld success rate, mean ± standard error over episodes:")
    typer.echo(format_table(table, list(config.tasks)))
