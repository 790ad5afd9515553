"""``hrp-pipeline probe``: what each frozen embedding knows about where the object, goal and hand are."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import DEMOS_DIR
from stages.common import ParamsOption, encoder_options, stage_params, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    encoder: Annotated[list[str], typer.Option(help="name=path of an encoder; repeat (default base, hrp).")] = [
        "base=models/base", "hrp=models/hrp"],  # noqa: B006
    demos: Annotated[Path, typer.Option(help="The demos output (frames and their MuJoCo states).")] = DEMOS_DIR,
    metrics: Annotated[Path, typer.Option(help="The probe's R^2 table (JSON).")] = Path("metrics/probe.json"),
) -> None:
    """Cross-validated (by episode) ridge read-outs of the object, goal and hand position from the
    embedding of every probe.frame_stride-th demo frame, per encoder and task, with a random-init
    encoder as the control."""
    from hrp_pipeline.checkpoint_files import CheckpointError
    from hrp_pipeline.policy.train import PolicyConfig
    from hrp_pipeline.probe import ProbeConfig, format_probe, run_probe
    from hrp_pipeline.sim.config import REFERENCES, SimConfig

    with user_errors(CheckpointError):
        values = stage_params(params)
        config, tasks = ProbeConfig.from_params(values), list(SimConfig.from_params(values).tasks)
        encoders = encoder_options(encoder, reserved=REFERENCES)  # as evaluate: one list serves both
        table = run_probe(config, encoders, demos, tasks, metrics, PolicyConfig.from_params(values).embed_bf16)
    typer.echo("How well a linear read-out of the embedding finds each position (R^2 on held-out episodes):")
    typer.echo(format_probe(table, tasks))
