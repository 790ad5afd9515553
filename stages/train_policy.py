"""``hrp-pipeline train-policy``: the behaviour-cloning policies of one (encoder, seed), one per task."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import DEMOS_DIR, EMBEDDING_CACHE_DIR
from stages.common import ParamsOption, stage_params, user_errors


def main(
    encoder: Annotated[Path, typer.Option(help="An encoder in the native format (models/base, models/hrp).")],
    out: Annotated[Path, typer.Option(help="Output directory: one <task> policy folder each.")],
    task: Annotated[list[str] | None, typer.Option(
        help="A MetaWorld task, e.g. drawer-open-v3 (repeat for several; default: every task of sim.tasks).")] = None,
    seed: Annotated[int, typer.Option(help="Training seed (one of params.yaml's `seeds` in dvc.yaml).")] = 0,
    params: ParamsOption = Path("params.yaml"),
    demos: Annotated[Path, typer.Option(help="The demos output.")] = DEMOS_DIR,
    plots: Annotated[Path | None, typer.Option(help="dvclive directory: one <task> loss curve each.")] = None,
    reference: Annotated[str | None, typer.Option(
        help="A reference policy instead: proprio (no image), pose (the true object and goal pose from the "
             "simulator, no image) or random (a random encoder of --encoder's architecture).")] = None,
    cache: Annotated[Path, typer.Option(help="Frozen-mode demo embeddings kept across policy seeds (outside DVC's "
                                        "outputs): a seed after the first reads them.")] = EMBEDDING_CACHE_DIR,
    no_cache: Annotated[bool, typer.Option("--no-cache", help="Embed every task's demos, and keep none.")] = False,
) -> None:
    """Embed each task's demos with the encoder (frozen) or fine-tune it (finetune) and train a GMM
    policy per task, policy.workers tasks at a time (the same policies for any number)."""
    from hrp_pipeline.checkpoint_files import CheckpointError
    from hrp_pipeline.policy.train import EmbeddingCache, PolicyConfig, train_policies
    from hrp_pipeline.sim.config import SimConfig

    with user_errors(CheckpointError):
        values = stage_params(params)
        config = PolicyConfig.from_params(values)
        tasks = list(task) if task else list(SimConfig.from_params(values).tasks)
        kept = None if no_cache else EmbeddingCache(cache)
        metas = train_policies(config, encoder, demos, tasks, out, seed=seed, reference=reference, plots=plots,
                               cache=kept)
    what = {"proprio": "no image", "random": "random encoder", "pose": "true object and goal pose, no image"
            }.get(reference or "", f"{config.encoder_mode} encoder")
    for meta in metas:
        typer.echo(f"{meta['task']} on {reference or encoder}, seed {seed}: policy trained on {meta['n_frames']} "
                   f"frames ({meta['n_episodes']} demos, {what}), written to {out / meta['task']}")
    if kept is not None and kept.hits:
        typer.echo(f"{kept.hits} task(s)' demo embeddings from the embedding cache ({cache}): the same encoder, demos "
                   "and code embedded them for an earlier seed")
