"""The probe on many starts: is a position the embedding cannot give the policy missing from the
embedding, or from the demos?

The probe stage reads positions out of the demo frames (10 episodes per task by default), so a
position that stays put in an episode (assembly's peg, the goal; bin-picking's cube before the
grasp) takes only 10 values there, and a ridge read-out of 1,156 features fitted on 8 of them
rarely finds the direction that holds it. This script asks the same read-out the question with
more examples: one frame from the start of each of N independent starts per task (after one step
of zero action from ``SimEnv.reset``: where the policy starts), embedded as the policy embeds
them, with the probe stage's own fit (:func:`hrp_pipeline.probe.cross_validated_r2`, each start
its own fold group), for every number of starts in ``--starts``. Encoders: the checkout's base
and HRP encoders and the probe stage's random-init control. The tables are written as JSON
(``"by_starts"``: for each number of starts, the probe stage's ``{encoder: {task: {target:
R^2}}}``) and printed::

    python scripts/probe_starts.py --out reports/study/screens/starts/probe_starts.json   # after `make run`

What it cannot show: what a policy learns from 10 demos; start frames only (no hand moving, no
object carried); a linear read-out is a lower bound on what the embedding holds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import hrp_pipeline  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from hrp_pipeline import atomic
from hrp_pipeline.config import ConfigError
from hrp_pipeline.policy.train import PolicyConfig
from hrp_pipeline.precision import resolve_bf16
from hrp_pipeline.probe import ProbeConfig, _mean_row, cross_validated_r2, embedders, format_probe
from hrp_pipeline.sim.config import REFERENCES, SimConfig
from hrp_pipeline.sim.metaworld_env import make_env
from hrp_pipeline.sim.state import probe_targets
from stages.common import encoder_options, stage_params

START_STREAM = 7  # the starts' seeds: np.random.default_rng(START_STREAM), apart from demos' and evaluation's


def start_frames(task: str, n: int, image_size: int, camera: str) -> tuple[np.ndarray, np.ndarray]:
    """``(n, S, S, 3)`` frames and ``(n, 39)`` states of ``n`` starts of ``task``, each after one
    step of zero action."""
    seeds = np.random.default_rng(START_STREAM).integers(0, 2**31 - 1, size=n)
    frames, states = [], []
    with make_env(task, seed=0, image_size=image_size, camera=camera) as env:
        for seed in seeds:
            env.reset(seed=int(seed))
            # One still step: MetaWorld's reset state lags where it moved a body (drawer-open's
            # handle; docs/design.md, "The first frame"), the state after a step does not.
            obs = env.step(np.zeros(env.action_dim, np.float32))[0]
            frames.append(obs["image"])
            states.append(obs["state"])
    return np.stack(frames), np.stack(states)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--encoder", action="append", default=None, metavar="NAME=DIR",
                        help="native encoder dirs (default: base=models/base, hrp=models/hrp)")
    parser.add_argument("--starts", default="10,200", help="numbers of starts per task, comma-separated")
    parser.add_argument("--out", type=Path, required=True, help="the JSON table")
    args = parser.parse_args()
    try:  # params read and checked as the probe stage reads them
        values = stage_params(args.params)
        config, sim = ProbeConfig.from_params(values), SimConfig.from_params(values)
        encoders = encoder_options(args.encoder or ["base=models/base", "hrp=models/hrp"], reserved=REFERENCES)
    except ConfigError as err:
        raise SystemExit(f"error: {err}") from err
    counts = sorted({int(n) for n in args.starts.split(",")})
    if counts[0] < config.folds:
        raise SystemExit(f"error: --starts: at least {config.folds} starts (probe.folds) per task, got {counts[0]}")
    for name, path in encoders.items():
        if not (path / "encoder.safetensors").exists():
            raise SystemExit(f"error: --encoder {name}={path}: expected NAME=DIR of a native encoder (run `make run`)")
    bf16 = resolve_bf16(PolicyConfig.from_params(values).embed_bf16)
    tasks = list(sim.tasks)
    frames = {task: start_frames(task, counts[-1], sim.image_size, sim.camera) for task in tasks}
    print(f"probe_starts: {counts[-1]} start frames per task rendered", flush=True)
    tables = {str(n): {} for n in counts}
    for name, embed in embedders(encoders, bf16).items():
        for task in tasks:
            images, states = frames[task]
            features = embed(images)
            for n in counts:
                scores = cross_validated_r2(features[:n], probe_targets(states[:n]), np.arange(n), config)
                tables[str(n)].setdefault(name, {})[task] = scores
        for n in counts:
            tables[str(n)][name]["average"] = _mean_row([tables[str(n)][name][t] for t in tasks])
        print(f"probe_starts: {name} done", flush=True)
    named = [f"{name}={path}" for name, path in encoders.items()]
    atomic.write_json(args.out, {"by_starts": tables, "start_stream": START_STREAM, "tasks": tasks,
                                 "encoders": named, "embed_bf16": bool(bf16)})
    for n in counts:
        print(f"\nstart frames of {n} starts per task (after one still step):")
        print(format_probe(tables[str(n)], tasks))


if __name__ == "__main__":
    main()
