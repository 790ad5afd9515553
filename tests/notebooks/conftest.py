"""A tiny project laid out like ``make run`` leaves the repository, for the notebooks and docs/data.md.

Built once per session: a git + DVC copy of the project (``tests.helpers.copy_repo``), 4
procedural synthetic clips of 32 frames through the real ``ingest``, ``detect`` (classical) and
``extract`` commands, and the files of the robot half that are too slow to make for real here,
written with the library's own writers: a small ``metrics/eval.json``, ``eval_paired.json`` and
``eval_episodes.json`` from hand-made rollout outcomes, dvclive curves of both training stages,
one demos group. Everything is committed, so ``dvc exp show --json`` lists the baseline (and no
experiment). What it cannot show: real rollouts, real training curves, the realistic world.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tests.helpers import commit, copy_repo

TASKS = ["drawer-open-v3", "hammer-v3"]
TINY = {"future_offset": 15, "ingest": {"synthetic": {"n_clips": 4, "frames_per_clip": 32, "style": "procedural"}},
        "detect": {"workers": 1}, "extract": {"workers": 1}, "sim": {"tasks": TASKS, "eval_episodes": 4}}


def _rollouts() -> list[dict]:
    """Rows as the evaluate stage's workers return them: per (encoder, task, seed), the outcomes
    of its episodes from shared starts (base and HRP disagree on some starts, so pairs differ)."""
    outcomes = {"base": [1, 0, 0, 1], "hrp": [1, 1, 0, 1], "proprio": [0, 0, 0, 0], "random": [0, 1, 0, 0]}
    rows = []
    for k, task in enumerate(TASKS):
        for seed in (0, 1):
            starts = [1000 * seed + 10 * k + e for e in range(4)]
            for encoder, successes in outcomes.items():
                s = [bool(x) for x in np.roll(successes, seed + k)]
                rows.append({"encoder": encoder, "task": task, "seed": seed, "successes": s,
                             "steps": [120 if x else 500 for x in s], "seeds": starts})
    return rows


def _write_eval(root: Path) -> None:
    from hrp_pipeline.evaluation import eval_table, paired_table

    rows = _rollouts()
    metrics = root / "metrics"
    (metrics / "eval.json").write_text(json.dumps(eval_table(rows, ["base", "hrp", "proprio", "random"], TASKS),
                                                  indent=2))
    (metrics / "eval_paired.json").write_text(json.dumps(paired_table(rows, TASKS), indent=2))
    # The per-rollout rows exactly as hrp_pipeline.evaluation.run_evaluate writes them.
    episodes = [{"encoder": r["encoder"], "task": r["task"].removesuffix("-v3"), "policy_seed": r["seed"],
                 "episode": i, "start_seed": start, "success": int(s), "steps": steps}
                for r in rows for i, (s, steps, start) in enumerate(zip(r["successes"], r["steps"], r["seeds"]))]
    (metrics / "eval_episodes.json").write_text(json.dumps(episodes, indent=1))


def _write_curves(root: Path) -> None:
    from hrp_pipeline.training import DvcLiveLogger

    for stage, terms in (("base_encoder", ("loss", "mae")), ("pretrain", ("loss", "contact_l2", "hand_l2", "object_l2"))):
        logger = DvcLiveLogger(root / "dvclive" / stage)
        for step in range(10, 60, 10):
            logger(step, {term: 1.0 / step + 0.01 * i for i, term in enumerate(terms)})
        logger.close()


def _write_demos(root: Path) -> None:

    from hrp_pipeline import zarr_stores
    rng = np.random.default_rng(0)
    n = 12
    path = zarr_stores.demos_path(root / "data" / "demos", "drawer-open-v3")
    path.parent.mkdir(parents=True, exist_ok=True)
    zarr_stores.write_demos(path, rng.integers(0, 255, (n, 32, 32, 3), dtype=np.uint8), rng.normal(size=(n, 4)),
                         rng.uniform(-1, 1, (n, 4)), np.array([5, 12]), rng.normal(size=(n, 39)),
                         {"task": "drawer-open-v3", "camera": "top_cap2", "image_size": 32})


def _write_probe(root: Path) -> None:
    """metrics/probe.json from the probe's own writer, on two tiny encoders (the tiny demos have
    too few episodes to score: every R^2 is null, as a real run says for such a task)."""
    import torch

    from hrp_pipeline.encoders.checkpoints import save_native
    from hrp_pipeline.encoders.vit import VisionTransformer
    from hrp_pipeline.probe import ProbeConfig, run_probe

    encoders = {}
    for name in ("base", "hrp"):
        torch.manual_seed(len(name))
        encoders[name] = save_native(VisionTransformer(embed_dim=32, depth=1, num_heads=2, image_size=32),
                                     root / "models" / name)
    run_probe(ProbeConfig(), encoders, root / "data" / "demos", ["drawer-open-v3"], root / "metrics" / "probe.json",
              embed_bf16=False)


@pytest.fixture(scope="session")
def tiny_project(tmp_path_factory) -> Path:
    """The folder of a tiny project after ``make run`` (see the module docstring)."""
    from stages.cli import app

    root = tmp_path_factory.mktemp("notebook-project") / "repo"
    run = copy_repo(root, {**TINY, "detect": {**TINY["detect"], "cache_dir": str(root / ".cache" / "detect")}})
    params, data, metrics = str(root / "params.yaml"), root / "data", root / "metrics"
    for stage, args in (
        ("ingest", ["--out", data / "clips"]),
        ("detect", ["--clips", data / "clips", "--out", data / "detections", "--metrics", metrics / "detect.json"]),
        ("extract", ["--clips", data / "clips", "--detections", data / "detections", "--out", data / "labels",
                     "--metrics", metrics / "labels.json", "--qa", metrics / "labels_qa.json"]),
    ):
        result = CliRunner().invoke(app, [stage, "--params", params, *map(str, args)])
        assert result.exit_code == 0, result.output
    _write_eval(root)
    _write_curves(root)
    _write_demos(root)
    _write_probe(root)
    (root / ".gitignore").write_text("/data/\n/.cache/\n/models/\n")  # as in the repository: DVC outputs stay out of git
    commit(run, "baseline")
    return root
