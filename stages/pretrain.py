"""``hrp-pipeline pretrain``: HRP affordance fine-tuning of the base encoder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import CLIPS_DIR, LABELS_DIR
from stages.common import ParamsOption, stage_params, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    base: Annotated[Path, typer.Option(help="The base encoder (native format).")] = Path("models/base"),
    labels: Annotated[Path, typer.Option(help="The extract output.")] = LABELS_DIR,
    clips: Annotated[Path, typer.Option(help="The ingest output the labels refer to.")] = CLIPS_DIR,
    out: Annotated[Path, typer.Option(help="Output directory (native encoder + heads).")] = Path("models/hrp"),
    plots: Annotated[Path, typer.Option(help="dvclive directory for the per-term loss curves.")] = Path(
        "dvclive/pretrain"),
) -> None:
    """Fine-tune on the contact, hand and object labels (LayerNorms only by default); run under
    `torchrun --nproc_per_node N` for data-parallel training."""
    # Heavy imports here, not at the top: `hrp-pipeline --help` and other stages stay fast.
    from hrp_pipeline.checkpoint_files import CheckpointError
    from hrp_pipeline.pretrain.config import PretrainConfig
    from hrp_pipeline.pretrain.run import TRAIN_CACHE, run_pretrain

    with user_errors(CheckpointError):
        config = PretrainConfig.from_params(stage_params(params))
        run_pretrain(config, base, labels, clips, out, plots_dir=plots,
                     cache_root=params.resolve().parent / TRAIN_CACHE)
    typer.echo(f"HRP encoder written to {out}")
