"""``hrp-pipeline evaluate``: success rates of every policy, base vs HRP, like the paper's tables."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import ROLLOUT_CACHE_DIR
from stages.common import ParamsOption, encoder_options, stage_params, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    encoder: Annotated[list[str], typer.Option(help="name=path of an encoder; repeat (default base, hrp).")] = [
        "base=models/base", "hrp=models/hrp"],  # noqa: B006
    policies: Annotated[Path, typer.Option(help="Folder of <encoder>/seed-<seed>/<task> policies.")] = Path(
        "models/policies"),
    metrics: Annotated[Path, typer.Option(help="The success table (JSON).")] = Path("metrics/eval.json"),
    plot_rows: Annotated[Path, typer.Option(help="Per-episode rows for dvc plots.")] = Path("metrics/eval_episodes.json"),
    paired: Annotated[Path, typer.Option(help="HRP minus base over (seed, start) pairs (JSON).")] = Path(
        "metrics/eval_paired.json"),
    chart: Annotated[Path, typer.Option(help="Bar chart PNG.")] = Path("reports/eval.png"),
    gifs: Annotated[Path, typer.Option(help="Folder for one rollout GIF per task.")] = Path("reports/rollouts"),
    cache: Annotated[Path, typer.Option(help="Per-rollout cache (outside DVC's outputs); a rollout found "
                                             "there is not rolled out again.")] = ROLLOUT_CACHE_DIR,
    no_cache: Annotated[bool, typer.Option("--no-cache", help="Roll out every job, and keep none.")] = False,
) -> None:
    """Roll out every (encoder, task, seed) policy and the reference policies (sim.references)
    sim.eval_episodes times at fixed starts; print the table and the paired HRP-minus-base test."""
    from hrp_pipeline.evaluation import format_paired, format_table, run_evaluate
    from hrp_pipeline.rollouts import RolloutCache
    from hrp_pipeline.sim.config import REFERENCES, SimConfig

    from hrp_pipeline.checkpoint_files import CheckpointError

    with user_errors(CheckpointError):
        values = stage_params(params)
        config, seeds = SimConfig.from_params(values), values.top.seeds
        encoders = encoder_options(encoder, reserved=REFERENCES)
        kept = None if no_cache else RolloutCache(cache)
        table, pairs = run_evaluate(config, seeds, encoders, policies, metrics,
                                    plot_rows, chart, gifs, paired, cache=kept)
    if kept is not None and kept.hits:
        typer.echo(f"{kept.hits} rollout(s) from the rollout cache ({cache}): each the same policy, encoder, "
                   f"start, params and code as a rollout of a run before")
    typer.echo(f"MetaWorld success rate, mean ± standard error over {len(seeds)} seed(s) x "
               f"{config.eval_episodes} episodes:")
    typer.echo(format_table(table, list(config.tasks)))
    if pairs:
        typer.echo("Paired over (seed, start): exact McNemar per task and pooled, then the seed-aware test:")
        typer.echo(format_paired(pairs, list(config.tasks)))
