"""``hrp-pipeline rollouts``: one policy set (base, HRP or a reference) rolled out from fixed starts."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import ROLLOUTS_DIR
from stages.common import ParamsOption, stage_params, user_errors


def main(
    name: Annotated[str, typer.Option(help="The policy set: an encoder's name (base, hrp) or a reference "
                                           "(proprio, pose, random).")],
    params: ParamsOption = Path("params.yaml"),
    encoder: Annotated[Path | None, typer.Option(help="The encoder the policies were trained on (not for a "
                                                      "reference: its policies carry their own).")] = None,
    policies: Annotated[Path, typer.Option(help="Folder of <name>/seed-<seed>/<task> policies.")] = Path(
        "models/policies"),
    out: Annotated[Path | None, typer.Option(help="Output folder (default data/rollouts/<name>).")] = None,
) -> None:
    """Roll out the policies of NAME for every task and seed, sim.eval_episodes times from the
    starts every policy set shares; `evaluate` makes the tables."""
    from hrp_pipeline.checkpoint_files import CheckpointError
    from hrp_pipeline.evaluation import eval_table
    from hrp_pipeline.rollouts import run_rollouts
    from hrp_pipeline.sim.config import SimConfig

    with user_errors(CheckpointError):
        values = stage_params(params)
        config, seeds = SimConfig.from_params(values), values.top.seeds
        target = out if out is not None else ROLLOUTS_DIR / name
        rows = run_rollouts(config, seeds, name, encoder, policies, target)
    row = eval_table(rows, [name], list(config.tasks))[name]
    typer.echo(f"{name}: {row['average']['mean']:.2f} success over {row['average']['n']} rollouts "
               f"({len(seeds)} seed(s) x {config.eval_episodes} episodes x {len(config.tasks)} task(s)) -> {target}")
