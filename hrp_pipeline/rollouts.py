"""The ``rollouts`` stage: one policy set (base, HRP, or a reference) rolled out from fixed starts.

Each policy seed (params ``seeds``) is rolled out ``sim.eval_episodes`` times from its own starts
(:func:`hrp_pipeline.sim.evaluate.eval_starts`: every policy of a seed, base, HRP and the
reference rows, from the same starts), ``sim.eval_batch`` envs stepping together in each worker
(:func:`hrp_pipeline.sim.evaluate.run_episodes`). One stage per policy set (dvc.yaml's
``rollouts@<encoder>`` and ``rollouts_reference@<reference>``), so an experiment that changes
only HRP (an ablation, the labels) rolls out only HRP again, and DVC reuses the rest.

Output, ``data/rollouts/<name>/``: ``episodes.json``, one row per rollout
(:func:`episode_rows`); ``rollouts.json``, what they were made with
(:func:`rollout_record`), which ``evaluate`` checks against its params; and, for a policy that
sees images, ``<task>.gif`` of the first seed's first episode. ``evaluate`` makes the tables.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hrp_pipeline import atomic
from hrp_pipeline.config import ConfigError
from hrp_pipeline.contract import ROLLOUT_EPISODES, ROLLOUT_RECORD, MismatchedInputsError, read_json
from hrp_pipeline.parallel import map_in_workers
from hrp_pipeline.sim.config import REFERENCES, SimConfig


@dataclass(frozen=True)
class EvalJob:
    """One task and policy seed: the given policies of it (name, policy dir, encoder dir or "") in
    turn, from the same starts (:func:`evaluate_rows` gives each job one policy)."""

    task: str
    seed: int
    policies: tuple[tuple[str, str, str], ...]
    record: str  # the name whose first episode is recorded for the GIF ("" = none)


@dataclass
class _Worker:
    """What each worker process needs (parallel.map_in_workers' context), and the envs it keeps."""

    config: SimConfig
    envs: dict = field(default_factory=dict)  # render -> (task, envs), filled in the worker

    def envs_for(self, task: str, render: bool, count: int) -> list:
        """This worker's ``count`` envs of ``task`` (kept across jobs; one task at a time per kind)."""
        from hrp_pipeline.sim.evaluate import close_envs
        from hrp_pipeline.sim.metaworld_env import make_env

        config = self.config
        cached_task, envs = self.envs.get(render, ("", []))
        if cached_task != task:
            close_envs(envs)  # closed and collected before the next renderer exists (docs/reference.md section 8)
        while len(envs) < count:
            envs.append(make_env(task, seed=config.seed, image_size=config.image_size, camera=config.camera,
                                 render=render))
        self.envs[render] = (task, envs)
        return envs[:count]


def _run_job(worker: _Worker, job: EvalJob) -> list[dict]:
    import hrp_pipeline  # noqa: F401  (headless GL before mujoco)
    from hrp_pipeline.policy.train import load_policy
    from hrp_pipeline.sim.evaluate import eval_starts, run_episodes

    config = worker.config
    starts = eval_starts(config.seed, config.eval_episodes, job.seed)
    rows = []
    for name, policy_path, encoder_path in job.policies:
        policy = load_policy(Path(policy_path), Path(encoder_path) if encoder_path else None)
        envs = worker.envs_for(job.task, policy.needs_image, min(config.eval_batch, len(starts)))
        record = name == job.record and policy.needs_image  # a policy without images renders none
        results = run_episodes(envs, policy, starts, horizon=config.horizon, record_first=record)
        rows.append({"encoder": name, "task": job.task, "seed": job.seed, "successes": [r.success for r in results],
                     "steps": [r.steps for r in results], "seeds": [r.seed for r in results],
                     "frames": results[0].frames if record else []})
    return rows


def _init() -> None:
    import torch

    from hrp_pipeline.rendering import single_threaded_rasteriser

    single_threaded_rasteriser()
    torch.set_num_threads(1)  # also inline (workers: 1): small batches on 2 threads only spin



def policy_dir(policies_root: Path, encoder: str, task: str, seed: int) -> Path:
    """Where ``train_policy`` writes the policy of (encoder, task, seed): one stage per (encoder,
    seed) in dvc.yaml's matrix, one folder per task inside."""
    return Path(policies_root) / encoder / f"seed-{seed}" / task


def check_trained_on(encoders: dict[str, Path | None], policy_dirs: list[Path]) -> None:
    """Raise :class:`ConfigError` unless each policy in ``policy_dirs`` (under its encoder's name, as
    :func:`policy_dir` lays them out) was trained on the encoder ``encoders`` gives that name: a
    policy rolled out on another encoder's embedding would be measured silently wrong."""
    from hrp_pipeline.contract import POLICY_METADATA, read_json  # not policy.train: no torch here

    for folder in policy_dirs:
        name = folder.parent.parent.name
        if encoders.get(name) is None:
            continue
        meta = read_json(folder / POLICY_METADATA)
        if meta.get("reference") is None and Path(meta["encoder_dir"]).resolve() != Path(encoders[name]).resolve():
            raise ConfigError(f"{folder} was trained on the encoder {meta['encoder_dir']}, but --encoder "
                             f"{encoders[name]} would roll it out on another one; give "
                             f"--encoder {meta['encoder_dir']} (or re-train it: dvc repro)")


def evaluate_rows(config: SimConfig, seeds: tuple[int, ...], encoders: dict[str, Path | None],
                  policies_root: Path, record: str = "") -> list[dict]:
    """Per (policy, task, seed) rows of per-episode outcomes; ``encoders`` maps a name to its
    encoder directory, or to ``None`` for a reference policy that carries its own (or none).
    One job per (task, seed, policy) in worker processes (jobs of one task follow each other, so
    a worker mostly keeps its envs); every policy of a (task, seed) runs from the same starts."""
    tasks = list(config.tasks)
    names = list(encoders)
    missing = [str(policy_dir(policies_root, n, t, s)) for n in names for t in tasks for s in seeds
               if not policy_dir(policies_root, n, t, s).is_dir()]
    if missing:
        raise FileNotFoundError(f"no trained policy in {', '.join(missing)} (run the train_policy stages)")
    check_trained_on(encoders, [policy_dir(policies_root, n, t, s) for n in names for t in tasks for s in seeds])
    jobs = [EvalJob(task, seed, ((n, str(policy_dir(policies_root, n, task, seed)),
                                  str(encoders[n]) if encoders[n] is not None else ""),),
                    record if seed == seeds[0] else "")
            for task in tasks for seed in seeds for n in names]
    worker = _Worker(config)
    try:
        return [row for rows in map_in_workers(_run_job, jobs, config.workers, "evaluate: policy rollouts", _init,
                                               unit="policy", context=worker) for row in rows]
    finally:  # inline (workers: 1) the envs live here: closed before the next renderer exists
        from hrp_pipeline.sim.evaluate import close_envs

        for _, envs in worker.envs.values():
            close_envs(envs)


def write_gif(frames: list[np.ndarray], path: Path, every: int = 4, fps: int = 15) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames[::every]] or [Image.fromarray(frames[-1])]
    atomic.replace_atomically(path, lambda tmp: images[0].save(tmp, format="GIF", save_all=True,
                                                               append_images=images[1:], duration=int(1000 / fps),
                                                               loop=0))


def episode_rows(rows: list[dict]) -> list[dict]:
    """One row per rollout (``metrics/eval_episodes.json``): encoder, task (without ``-v3``), the
    policy seed, the episode's index and start seed, success (0/1) and steps."""
    return [{"encoder": r["encoder"], "task": r["task"].removesuffix("-v3"), "policy_seed": r["seed"],
             "episode": i, "start_seed": start, "success": int(s), "steps": steps}
            for r in rows for i, (s, steps, start) in enumerate(zip(r["successes"], r["steps"], r["seeds"]))]


def rollout_record(config: SimConfig, seeds: tuple[int, ...], name: str, encoder_dir: Path | None) -> dict:
    """What a rollouts folder was made with: the policy set, its encoder, and every param that
    decides which episodes it holds (``evaluate`` refuses a folder made with others)."""
    return {"name": name, "encoder_dir": str(encoder_dir) if encoder_dir is not None else None,
            "tasks": list(config.tasks), "seeds": list(seeds), "eval_episodes": config.eval_episodes,
            "horizon": config.horizon, "seed": config.seed, "image_size": config.image_size, "camera": config.camera}


def run_rollouts(config: SimConfig, seeds: tuple[int, ...], name: str, encoder_dir: Path | None,
                 policies_root: Path, out_dir: Path) -> list[dict]:
    """Roll out the policies of ``name`` (every task and seed) and write ``out_dir`` whole or not at
    all. ``encoder_dir``: the encoder they were trained on; ``None`` for a reference policy set
    (:data:`~hrp_pipeline.sim.config.REFERENCES`), which carries its own or none."""
    if name in REFERENCES and encoder_dir is not None:
        raise ConfigError(f"--name {name} is a reference policy set (its policies carry their own encoder or "
                          f"none): leave out --encoder")
    if name not in REFERENCES and encoder_dir is None:
        raise ConfigError(f"--name {name} needs --encoder: the encoder its policies were trained on "
                          f"(e.g. --encoder models/{name})")
    atomic.check_output_folder(Path(out_dir), "the rollouts")
    rows = evaluate_rows(config, seeds, {name: encoder_dir}, policies_root, record=name)
    with atomic.atomic_directory(Path(out_dir)) as tmp:
        atomic.write_json(tmp / ROLLOUT_EPISODES, episode_rows(rows), indent=1)
        atomic.write_json(tmp / ROLLOUT_RECORD, rollout_record(config, seeds, name, encoder_dir))
        for r in rows:
            if r["frames"]:
                write_gif(r["frames"], tmp / f"{r['task']}.gif")
    return rows


def read_rollouts(folder: Path, name: str, config: SimConfig, seeds: tuple[int, ...]) -> list[dict]:
    """The per-rollout rows of ``folder`` (made by :func:`run_rollouts` for ``name``), after checking
    that they were made for these params: rows of other seeds, tasks or starts would be tabled
    silently wrong."""
    folder = Path(folder)
    if not (folder / ROLLOUT_RECORD).is_file():
        raise FileNotFoundError(f"no rollouts of {name} in {folder} (run them: dvc repro, or hrp-pipeline rollouts "
                                f"--name {name} --out {folder})")
    record = read_json(folder / ROLLOUT_RECORD)
    wanted = rollout_record(config, seeds, name, None)
    differ = [key for key in wanted if key != "encoder_dir" and record.get(key) != wanted[key]]
    if differ:
        key = differ[0]
        raise MismatchedInputsError(f"{folder} holds rollouts made with {key} = {record.get(key)!r}, but the params "
                                    f"give {wanted[key]!r}: roll them out again (dvc repro)")
    return read_json(folder / ROLLOUT_EPISODES, list)
