"""Evaluation rollouts: every (task, policy seed, policy) job in worker processes, and their cache.

Each policy seed (params ``seeds``) is rolled out ``sim.eval_episodes`` times from its own starts
(:func:`hrp_pipeline.sim.evaluate.eval_starts`: every policy of a seed, base, HRP and the
reference rows, from the same starts), ``sim.eval_batch`` envs stepping together in each worker
(:func:`hrp_pipeline.sim.evaluate.run_episodes`). All jobs of a run share the workers, so a long
job of one policy overlaps short ones of another.

:class:`RolloutCache` keeps each rollout's outcome under a key of everything it depends on (the
policy's and its encoder's files, its start and the rollout params, the source of the project
files a rollout imports and the libraries that step, render and compute), outside every DVC
output (``.cache/rollouts``): an experiment that changes only HRP (an ablation, the labels)
re-runs ``evaluate``, but rolls out only HRP again, one with more episodes or seeds rolls out
only the starts no run had (the starts of a seed are a prefix of its longer lists), and an edit
to code no rollout imports (the report, the paired test) rolls out nothing but the first start
of each recorded job. Outcomes do not depend on the batch or the workers (docs/design.md), so a
cached rollout is the rollout run again."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hrp_pipeline import atomic
from hrp_pipeline.config import ConfigError
from hrp_pipeline.hashing import code_fingerprint, folder_fingerprint, json_sha256
from hrp_pipeline.parallel import map_long_first
from hrp_pipeline.references import WITHOUT_ENCODER
from hrp_pipeline.sim.config import SimConfig


@dataclass(frozen=True)
class EvalJob:
    """One task and policy seed: the given policies of it (name, policy dir, encoder dir or "") in
    turn, from the same starts (:func:`evaluate_rows` gives each job one policy)."""

    task: str
    seed: int
    policies: tuple[tuple[str, str, str], ...]
    record: str  # the name whose first episode is recorded for the GIF ("" = none)
    starts: tuple[int, ...]  # the reset seeds to roll out (evaluate_rows: those the cache does not hold)

    def records(self) -> bool:
        """Whether one of this job's policies has its first episode recorded (the GIF's frames)."""
        return any(name == self.record for name, _, _ in self.policies)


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
    from hrp_pipeline.sim.evaluate import run_episodes

    config = worker.config
    starts = list(job.starts)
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
                             f"{name}={encoders[name]} would roll it out on another one; give "
                             f"--encoder {name}={meta['encoder_dir']} (or re-train it: dvc repro)")


def _renders(job: EvalJob) -> bool:
    """Whether ``job``'s policy renders and embeds every step (an encoder's, or the random-init
    reference's), as the references without an encoder do not (an encoder's name is never a
    reference's: ``encoder_options``' ``reserved`` in stages/common.py)."""
    return any(name not in WITHOUT_ENCODER for name, _, _ in job.policies)


def evaluate_rows(config: SimConfig, seeds: tuple[int, ...], encoders: dict[str, Path | None],
                  policies_root: Path, record: str = "", cache: RolloutCache | None = None) -> list[dict]:
    """Per (policy, task, seed) rows of per-episode outcomes; ``encoders`` maps a name to its
    encoder directory, or to ``None`` for a reference policy that carries its own (or none).
    One job per (task, seed, policy) in worker processes, the jobs that render first (the long
    ones), then the blind references' (within each, jobs of one task follow each other, so a worker
    mostly keeps its envs); every policy of a (task, seed) runs from the same starts.
    With ``cache``, a rollout whose key it holds is not rolled out again (a recorded job rolls out
    its first start, whose frames make the GIF, and takes the others from the cache like any
    job); ``cache.hits`` counts them."""
    from hrp_pipeline.sim.evaluate import eval_starts

    tasks = list(config.tasks)
    names = list(encoders)
    missing = [str(policy_dir(policies_root, n, t, s)) for n in names for t in tasks for s in seeds
               if not policy_dir(policies_root, n, t, s).is_dir()]
    if missing:
        raise FileNotFoundError(f"no trained policy in {', '.join(missing)} (run the train_policy stages)")
    check_trained_on(encoders, [policy_dir(policies_root, n, t, s) for n in names for t in tasks for s in seeds])
    jobs = [EvalJob(task, seed, ((n, str(policy_dir(policies_root, n, task, seed)),
                                  str(encoders[n]) if encoders[n] is not None else ""),),
                    record if seed == seeds[0] else "", tuple(eval_starts(config.seed, config.eval_episodes, seed)))
            for task in tasks for seed in seeds for n in names]
    use_cache = cache is not None
    keys = [cache.keys(job, config) if use_cache else {} for job in jobs]
    found = [{start: outcome for start, key in job_keys.items()
              if not (job.records() and start == job.starts[0]) and (outcome := cache.get(key)) is not None}
             for job, job_keys in zip(jobs, keys)]
    todo = [replace(job, starts=tuple(s for s in job.starts if s not in job_found))
            for job, job_found in zip(jobs, found)]
    worker = _Worker(config)
    try:
        ran = [k for k, part in enumerate(todo) if part.starts]  # the jobs that roll anything out
        new: dict[int, dict] = {}  # job -> {start: outcome} of what it rolled out
        frames: dict[int, list] = {}
        # The jobs that render and embed every step start before the blind references' (each kind in
        # task order, so a worker mostly keeps its envs). Outcomes do not depend on which worker runs
        # a job or after what (docs/design.md): only the wall time does. Each job's rollouts enter
        # the cache as it comes back, so an interrupted run keeps what it finished.
        for i, (row,) in map_long_first(_run_job, [todo[k] for k in ran], _renders,
                                          config.workers, "evaluate: policy rollouts", initializer=_init,
                                          unit="policy", context=worker) if ran else ():
            k = ran[i]
            new[k] = {start: {"success": bool(success), "steps": int(steps)}
                      for start, success, steps in zip(row["seeds"], row["successes"], row["steps"], strict=True)}
            frames[k] = row["frames"]
            for start, outcome in new[k].items() if use_cache else ():
                cache.put(keys[k][start], outcome)
        rows = []
        for k, (job, job_found) in enumerate(zip(jobs, found)):
            outcomes = {**job_found, **new.get(k, {})}
            ((name, _, _),) = job.policies
            rows.append({"encoder": name, "task": job.task, "seed": job.seed,
                         "successes": [outcomes[s]["success"] for s in job.starts],
                         "steps": [outcomes[s]["steps"] for s in job.starts], "seeds": list(job.starts),
                         "frames": frames.get(k, [])})
        if use_cache:
            cache.hits += sum(len(job_found) for job_found in found)
        return rows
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


class RolloutCache:
    """One JSON file per rollout (its success and steps), keyed by :meth:`keys`; written by rename
    (whole or not at all, never into an existing file), so a killed run or a concurrent one leaves
    no half entry."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.hits = 0

    def keys(self, job: EvalJob, config: SimConfig) -> dict[int, str]:
        """The key of each of the job's rollouts, by its start (the job has one policy)."""
        ((name, policy, encoder),) = job.policies
        payload = {"code": code_fingerprint(__name__), "task": job.task, "seed": job.seed, "horizon": config.horizon,
                   "image_size": config.image_size, "camera": config.camera, "policy": name,
                   "files": (folder_fingerprint(policy), folder_fingerprint(encoder) if encoder else "")}
        return {start: json_sha256({**payload, "start": int(start)}) for start in job.starts}

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> dict | None:
        """The rollout's ``{"success", "steps"}``, or ``None`` if the cache has none (a damaged
        entry counts as none: it is rolled out again and replaced)."""
        from hrp_pipeline.contract import DamagedStoreError, read_json

        if not self.path(key).is_file():
            return None
        try:
            outcome = read_json(self.path(key))
        except DamagedStoreError:
            return None
        if not isinstance(outcome, dict) or set(outcome) != {"success", "steps"}:
            return None
        return outcome

    def put(self, key: str, outcome: dict) -> None:
        atomic.write_json(self.path(key), outcome)
