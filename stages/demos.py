"""``hrp-pipeline demos``: MetaWorld expert demonstrations for every task."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import DEMOS_DIR
from stages.common import ParamsOption, stage_params, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    out: Annotated[Path, typer.Option(help="Output directory: one <task>.zarr per task.")] = DEMOS_DIR,
) -> None:
    """Render sim.demos_per_task successful scripted-expert demos per task (failed ones counted)."""
    # Heavy imports here, not at the top: `hrp-pipeline --help` and other stages stay fast.
    from hrp_pipeline.sim.config import SimConfig
    from hrp_pipeline.sim.demos import run_demos

    with user_errors():
        summary = run_demos(SimConfig.from_params(stage_params(params)), out)
    for task, s in summary["tasks"].items():
        typer.echo(f"{task}: {s['episodes']} demos, {s['frames']} frames, {s['failed']} failed expert rollouts")
    typer.echo(f"wrote {out}")
