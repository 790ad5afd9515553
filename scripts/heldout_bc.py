"""Held-out demos: does the policy's input let the BC head generalise to an episode it has not seen?

A rollout screen costs about an hour here and resolves about 0.1; this asks a narrower question in
about half an hour (the three image tasks, 2 workers, a slow 2-core host). For every row (encoder,
or reference: ``proprio``, ``pose``, ``random``) and task, the policy head is trained with
``train-policy``'s recipe (``policy.*`` of params.yaml: steps, batch, Adam's learning rate and
weight decay, dropout, the GMM head, the seed's batches; Adam unfused here) on the demos of all
but a fold of episodes, and scored on the held-out fold's frames: the mean negative log-likelihood of the demo
actions, and the mean squared error of the most likely mode's mean (env units). Folds by episode,
never by frame: ``--folds`` runs of consecutive episodes (the probe's number of folds, not its
GroupKFold split), so frames of one demo are never both fitted and scored.
The embeddings are the frozen policy's own (:func:`hrp_pipeline.policy.train.embed_demos`), the
random-init encoder that of policy seed ``--seed`` (as ``train-policy --reference random`` draws it).
Given a study's per-rollout rows (``--episodes``), it also prints the rank correlation of the
held-out error with the success rate, over the (row, task) cells both have and within each task
(``--table`` correlates a kept table again, without training), so it says how far the cheap
number can stand in for rollouts::

    python scripts/heldout_bc.py --out reports/study/screens/heldout/heldout.json \\
        --episodes reports/study/study/eval_episodes.json                            # after `make run`

What it cannot show: closed-loop behaviour (a rollout visits states no demo visits, and errors
compound); how far a lower error moves the success rate, beyond the printed correlation.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from hrp_pipeline import atomic, zarr_stores
from hrp_pipeline.config import ConfigError
from hrp_pipeline.contract import EMBEDDING_CACHE_DIR
from hrp_pipeline.encoders.checkpoints import load_encoder
from hrp_pipeline.evaluation import IMAGE_TASKS
from hrp_pipeline.parallel import map_in_workers
from hrp_pipeline.policy.policy import ACTION, EMBEDDING, PROPRIO, BCPolicy, bc_loss
from hrp_pipeline.policy.train import (RANDOM_ENCODER_SEED_OFFSET, EmbeddingCache, PolicyConfig, batch_sampler,
                                       embed_demos, image_head_options, random_encoder_like, resolved_precision)
from hrp_pipeline.sim.state import pose_features
from hrp_pipeline.training import LoopConfig, train_loop
from stages.common import encoder_options, stage_params

REFERENCE_ROWS = ("proprio", "pose", "random")


def row_features(row: str, encoders: dict[str, Path], demos, demos_task: Path, config: PolicyConfig,
                 seed: int) -> np.ndarray:
    """``(N, D)`` policy input besides proprio of ``row`` for one task's demos (``demos``, the open
    store at ``demos_task``): an encoder's frozen embedding (read from train-policy's embedding
    cache where it holds it), ``random`` (the first encoder's architecture, policy seed ``seed``),
    ``pose``, or ``proprio`` (no columns)."""
    if row == "proprio":
        return np.zeros((demos["actions"].shape[0], 0), np.float32)
    if row == "pose":
        return pose_features(demos["states"][:])
    cache = EmbeddingCache(EMBEDDING_CACHE_DIR)  # train-policy's

    def embed():  # the encoder is loaded only when the cache does not hold its embedding
        encoder = load_encoder(encoders[row if row != "random" else next(iter(encoders))], "native")
        if row == "random":
            encoder = random_encoder_like(encoder, seed + RANDOM_ENCODER_SEED_OFFSET)
        policy = BCPolicy(encoder.out_dim, 4, 4, encoder=encoder, embed_bf16=config.embed_bf16)
        return embed_demos(policy, demos["images"][:])

    key = cache.key(encoders[row], demos_task, config.embed_bf16) if row != "random" else None
    return cache.get_or_embed(key, embed).numpy()


def score_cell(context: dict, cell: tuple[str, str]) -> dict[str, float]:
    """The held-out scores of one (task, row) (a worker's job)."""
    task, row = cell
    demos_task = zarr_stores.demos_path(context["demos"], task)
    demos = zarr_stores.open_demos(demos_task)
    features = row_features(row, context["encoders"], demos, demos_task, context["config"], context["seed"])
    return heldout_scores(features, demos["proprio"][:], demos["actions"][:],
                          zarr_stores.episode_of_rows(demos["episode_ends"][:]), context["config"], context["folds"],
                          context["seed"], image_head_options(context["config"], row))


def heldout_scores(features: np.ndarray, proprio: np.ndarray, actions: np.ndarray, groups: np.ndarray,
                   config: PolicyConfig, folds: int, seed: int, head_options: dict | None = None) -> dict[str, float]:
    """Mean held-out NLL and action MSE over ``folds`` folds of the episodes (``groups``);
    ``head_options`` (:func:`image_head_options`: ``embed_dropout``, ``embed_components``) read
    ``features`` as train-policy's image rows do (the projection fitted on each training split)."""
    episodes = np.unique(groups)
    nll, mse = [], []
    for held in np.array_split(episodes, min(folds, len(episodes))):
        test, train = np.isin(groups, held), ~np.isin(groups, held)
        torch.manual_seed(seed)
        policy = BCPolicy(features.shape[1], proprio.shape[1], actions.shape[1], config.hidden, config.dropout,
                          config.modes, **(head_options or {}))
        policy.fit_normaliser(proprio[train], actions[train])
        policy.fit_projection(torch.from_numpy(features[train]))
        data = {EMBEDDING: torch.from_numpy(features[train]), PROPRIO: torch.from_numpy(proprio[train]),
                ACTION: torch.from_numpy(actions[train])}
        optimizer = torch.optim.Adam(policy.trainable_parameters(), lr=config.lr, weight_decay=config.weight_decay)
        train_loop(policy, optimizer, batch_sampler(data, config.batch_size), bc_loss,
                   LoopConfig(config.steps, config.batch_size, seed, False, config.steps, config.steps))
        policy.eval()
        batch = {EMBEDDING: torch.from_numpy(features[test]), PROPRIO: torch.from_numpy(proprio[test]),
                 ACTION: torch.from_numpy(actions[test])}
        with torch.no_grad():
            loss, _ = bc_loss(policy, batch)
            params = policy.head.params(policy.features(batch))
            best = params.means[torch.arange(len(params.logits)), params.logits.argmax(-1)]
            error = ((policy.unnormalise_action(best) - batch[ACTION]) ** 2).mean()
        nll.append(float(loss))
        mse.append(float(error))
    return {"nll": round(float(np.mean(nll)), 4), "action_mse": round(float(np.mean(mse)), 6)}


def success_rates(path: Path) -> dict[tuple[str, str], float]:
    """``(row, task) -> success rate`` from per-rollout rows (evaluate's ``eval_episodes.json``)."""
    cells: dict[tuple[str, str], list[int]] = {}
    for row in json.loads(path.read_text()):
        cells.setdefault((row["encoder"], row["task"]), []).append(int(row["success"]))
    return {cell: float(np.mean(values)) for cell, values in cells.items()}


def against_success(table: dict[str, dict], rates: dict[tuple[str, str], float], source: Path) -> dict | None:
    """Spearman's rank correlation of the held-out action error with the success rate: over every
    (row, task) cell both have (which task difficulty alone can drive), and within each task over
    its rows (what a screen of one task's rows needs). Printed too; None with fewer than 3 cells."""
    cells = [(name, task) for name, tasks in table.items() for task in tasks if (name, task) in rates]
    if len(cells) < 3:
        return None
    rho, p = spearmanr([table[n][t]["action_mse"] for n, t in cells], [rates[(n, t)] for n, t in cells])
    print(f"held-out action MSE against success over {len(cells)} (row, task) cells of {source}: "
          f"Spearman {rho:+.2f} (p = {p:.3g}; negative: a lower error goes with more success)")
    within = {}
    for task in sorted({t for _, t in cells}):
        names = [n for n, t in cells if t == task]
        if len(names) >= 3:
            r, _ = spearmanr([table[n][task]["action_mse"] for n in names], [rates[(n, task)] for n in names])
            within[task] = round(float(r), 4)
            order = sorted(names, key=lambda n: table[n][task]["action_mse"])
            print(f"  within {task} ({len(names)} rows): Spearman {r:+.2f}; lowest error first: "
                  + ", ".join(f"{n} {table[n][task]['action_mse']:.3f} ({rates[(n, task)]:.2f})" for n in order))
    return {"episodes": str(source), "cells": len(cells), "spearman_mse_vs_success": round(float(rho), 4),
            "p": round(float(p), 4), "within_task": within}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--encoder", action="append", default=None,
                        help="name=path of an encoder; repeat (default base=models/base, hrp=models/hrp)")
    parser.add_argument("--demos", type=Path, default=Path("data/demos"))
    parser.add_argument("--tasks", default=",".join(IMAGE_TASKS), help="comma-separated (default: the image tasks)")
    parser.add_argument("--folds", type=int, default=5, help="folds of the episodes (default 5, as the probe's)")
    parser.add_argument("--seed", type=int, default=0, help="the policy seed (initialisation, batches, random-init)")
    parser.add_argument("--episodes", type=Path, default=None, help="a study's eval_episodes.json to correlate with")
    parser.add_argument("--workers", type=int, default=2, help="processes, one (task, row) cell each (default 2)")
    parser.add_argument("--table", type=Path, default=None,
                        help="a kept table of this script: only correlate it with --episodes again (no training)")
    parser.add_argument("--out", type=Path, required=True, help="where the table goes (JSON)")
    args = parser.parse_args()
    if args.table is not None:
        if args.episodes is None:
            raise SystemExit("error: --table only correlates a kept table again: give --episodes too")
        out = json.loads(args.table.read_text())
        out["vs_success"] = against_success(out["rows"], success_rates(args.episodes), args.episodes)
        atomic.write_json(args.out, out)
        return
    try:
        values = stage_params(args.params)
        config = resolved_precision(PolicyConfig.from_params(values))
        encoders = encoder_options(args.encoder or ["base=models/base", "hrp=models/hrp"], reserved=REFERENCE_ROWS)
    except ConfigError as error:
        raise SystemExit(f"error: {error}") from None
    if config.encoder_mode != "frozen" or config.frozen_copies:
        raise SystemExit("error: the held-out check trains frozen-mode heads on plain embeddings: "
                         "policy.encoder_mode frozen, policy.frozen_copies 0")
    if args.folds < 2:
        raise SystemExit(f"error: --folds must be at least 2, got {args.folds}")
    tasks = args.tasks.split(",")
    for task in tasks:  # every task's demos are there and readable, before the first fit
        zarr_stores.open_demos(zarr_stores.demos_path(args.demos, task))
    cells = [(task, row) for task in tasks for row in (*encoders, *REFERENCE_ROWS)]
    context = {"demos": args.demos, "encoders": encoders, "config": config, "folds": args.folds, "seed": args.seed}
    table: dict[str, dict] = {}
    for (task, row), scores in zip(cells, map_in_workers(score_cell, cells, args.workers, "held-out BC",
                                                          unit="cell", context=context)):
        table.setdefault(row, {})[task.removesuffix("-v3")] = scores
        print(f"{task:24s} {row:8s} held-out NLL {scores['nll']:+8.3f}  action MSE {scores['action_mse']:.4f}",
              flush=True)
    out = {"params": {"folds": args.folds, "seed": args.seed, "policy": {k: getattr(config, k) for k in (
        "steps", "batch_size", "lr", "weight_decay", "hidden", "dropout", "modes")}}, "rows": table}
    if args.episodes is not None:
        out["vs_success"] = against_success(table, success_rates(args.episodes), args.episodes)
    atomic.write_json(args.out, out)


if __name__ == "__main__":
    main()
