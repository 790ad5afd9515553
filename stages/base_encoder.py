"""``hrp-pipeline base-encoder``: the encoder HRP starts from (MAE on the frames, random, or a checkpoint)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import CLIPS_DIR
from stages.common import ParamsOption, stage_params, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    clips: Annotated[Path, typer.Option(help="The ingest output (MAE trains on its frames).")] = CLIPS_DIR,
    out: Annotated[Path, typer.Option(help="Output directory (native encoder).")] = Path("models/base"),
    plots: Annotated[Path, typer.Option(help="dvclive directory for the MAE loss curve.")] = Path(
        "dvclive/base_encoder"),
) -> None:
    """Build the base encoder (encoder.init: mae | random | checkpoint) and save it in the native format."""
    # Heavy imports here, not at the top: `hrp-pipeline --help` and other stages stay fast.
    from hrp_pipeline.checkpoint_files import CheckpointError
    from hrp_pipeline.pretrain.config import EncoderConfig
    from hrp_pipeline.pretrain.run import run_base_encoder

    with user_errors(CheckpointError):
        base = params.resolve().parent
        config = EncoderConfig.from_params(stage_params(params))
        source = run_base_encoder(config, clips, out, base_dir=base, plots_dir=plots)
    typer.echo(f"base encoder ({source['init']}) written to {out}")
