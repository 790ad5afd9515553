"""``hrp-pipeline train-policy``: a behaviour-cloning policy for one (encoder, task)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import DEMOS_DIR
from stages.common import ParamsOption, user_errors


def main(
    encoder: Annotated[Path, typer.Option(help="An encoder in the native format (models/base, models/hrp).")],
    task: Annotated[str, typer.Option(help="A MetaWorld task, e.g. drawer-open-v3.")],
    out: Annotated[Path, typer.Option(help="Output directory for the policy.")],
    seed: Annotated[int, typer.Option(help="Training seed (one of params.yaml's `seeds` in dvc.yaml).")] = 0,
    params: ParamsOption = Path("params.yaml"),
    demos: Annotated[Path, typer.Option(help="The demos output.")] = DEMOS_DIR,
    plots: Annotated[Path | None, typer.Option(help="dvclive directory for the loss curve.")] = None,
    reference: Annotated[str | None, typer.Option(
        help="A reference policy instead: proprio (no image) or random (a random encoder of --encoder's "
             "architecture).")] = None,
) -> None:
    """Embed the task's demos with the encoder (frozen) or fine-tune it (finetune), train a GMM policy."""
    from hrp_pipeline.config import load_params
    from hrp_pipeline.encoders.checkpoints import CheckpointError
    from hrp_pipeline.policy.train import PolicyConfig, run_train_policy
    from hrp_pipeline.pretrain.run import DvcLiveLogger

    with user_errors(CheckpointError):
        config = PolicyConfig.from_params(load_params(params))
        if config.encoder_mode == "frozen" or reference == "proprio":
            import torch

            # Only small MLP steps: one thread is as fast, and two spin badly on a busy machine
            # (measured under load: 24 ms vs 437 ms per step).
            torch.set_num_threads(1)
        logger = DvcLiveLogger(plots)
        meta = run_train_policy(config, encoder, demos, task, out, seed=seed, log=logger, reference=reference)
        logger.close()
    what = {"proprio": "no image", "random": "random encoder"}.get(reference or "", f"{config.encoder_mode} encoder")
    typer.echo(f"{task} on {reference or encoder}, seed {seed}: policy trained on {meta['n_frames']} frames "
               f"({meta['n_episodes']} demos, {what}), written to {out}")
