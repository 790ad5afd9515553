"""The ``train_policy`` stage: GMM behaviour-cloning policies on one encoder, one per task.

``frozen`` (the CPU default, as in CortexBench): the encoder embeds every demo frame once, through
the same :meth:`BCPolicy.embed_frozen` that embeds the live frames at evaluation (bfloat16 weights
with ``embed_bf16``), and the policy trains on the cached embeddings. ``finetune`` (the
paper's protocol): the encoder trains end to end on augmented images. Either way the one
training loop of :mod:`hrp_pipeline.training` runs it, seeded and resumable.

Reference policies (the evaluation's rows that show what any encoder adds), one registered name
each in :data:`REFERENCES`: ``proprio``, the same policy with no image at all (proprioception
only: the floor); ``random``, the same policy on a frozen encoder of the base's architecture with
random weights (seeded by the policy seed), saved inside the policy directory; ``pose``, the same
policy given the true object and goal pose from the MuJoCo state instead of an image
(privileged: the ceiling of what seeing the scene can give this BC head; no rendering).

One stage trains every task's policy of one (encoder, seed) (:func:`train_policies`), in
``policy.workers`` processes: each policy depends only on its own (encoder, task, seed), so the
policies are the same for any number of workers and in any order.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Annotated, ClassVar

import numpy as np
import safetensors.torch
import torch



from hrp_pipeline import atomic, contract, zarr_stores
from hrp_pipeline.checkpoint_files import CheckpointError
from hrp_pipeline.contract import POLICY_METADATA, POLICY_WEIGHTS
from hrp_pipeline.config import (POSITIVE, TRUE_FALSE_AUTO, Check, ConfigError, Params, at_least, from_mapping,
                                 one_of, result_fields, section, within)
from hrp_pipeline.encoders.checkpoints import load_encoder, save_native
from hrp_pipeline.encoders.vit import VisionTransformer
from hrp_pipeline.hashing import code_fingerprint, folder_fingerprint, json_sha256
from hrp_pipeline.parallel import map_in_workers
from hrp_pipeline.precision import AUTO, announce, resolve_bf16
from hrp_pipeline.references import REFERENCES, WITHOUT_ENCODER
from hrp_pipeline.policy.policy import ACTION, AUG_SEED, EMBEDDING, IMAGE, PROPRIO, BCPolicy, augment_seeds, bc_loss
from hrp_pipeline.sim.state import POSE_DIM, pose_features
from hrp_pipeline.training import LoopConfig, train_loop

ENCODER_MODES = ("frozen", "finetune")
RANDOM_ENCODER_DIR = "encoder"  # inside a ``random`` reference policy's directory
RANDOM_ENCODER_SEED_OFFSET = 7_919  # its weights' seed: policy seed + this


@section
class PolicyConfig:
    encoder_mode: Annotated[str, one_of(ENCODER_MODES)] = "frozen"  # frozen | finetune
    steps: Annotated[int, at_least(1)] = 2000
    batch_size: Annotated[int, at_least(1)] = 64
    lr: Annotated[float, POSITIVE] = 1e-4  # Adam (paper: 1e-4, weight decay 1e-4)
    weight_decay: Annotated[float, at_least(0)] = 1e-4
    hidden: Annotated[tuple[int, ...], Check(lambda h: all(n >= 1 for n in h), "must be layer widths >= 1")] = (512, 512)
    dropout: Annotated[float, within(0, 1, low_open=False, high_open=True)] = 0.2
    #: dropout on the image embedding's columns as the head reads them (not proprio, not the pose
    #: reference's numbers): a ridge-like penalty on the embedding (0: none, the paper's head)
    embed_dropout: Annotated[float, within(0, 1, low_open=False, high_open=True)] = 0.0
    #: frozen mode: the head reads the image embedding through its first this many principal
    #: components, fitted on the policy's own demo embeddings (0: the whole embedding, the paper's head)
    embed_components: Annotated[int, at_least(0)] = 0
    modes: Annotated[int, at_least(1)] = 5
    augment: bool = True  # random resized crop + blur (finetune mode; frozen embeddings are fixed)
    #: frozen mode: each demo frame also embedded this many times augmented (crop + blur, as
    #: finetune mode), one of its 1 + frozen_copies embeddings drawn per sample and step (0: none)
    frozen_copies: Annotated[int, at_least(0)] = 0
    bf16: Annotated[bool | str, TRUE_FALSE_AUTO] = AUTO  # finetune mode: autocast (hrp_pipeline.precision)
    embed_bf16: Annotated[bool | str, TRUE_FALSE_AUTO] = AUTO  # frozen mode: demos and live frames embedded in bf16
    log_every: Annotated[int, at_least(1)] = 100
    checkpoint_every: Annotated[int, at_least(1)] = 1000
    workers: Annotated[int, at_least(1)] = 2  # processes training tasks' policies at once (same policies for any)

    #: What the train_policy stages read: this section, and which tasks' policies to train.
    PARAMS: ClassVar[tuple[str, ...]] = ("policy", "sim.tasks")

    def __post_init__(self) -> None:
        if self.encoder_mode == "finetune" and self.embed_components:
            raise ConfigError(f"policy.embed_components={self.embed_components} projects a frozen embedding, but "
                              "policy.encoder_mode is finetune: set policy.embed_components=0 with it")

    @classmethod
    def from_params(cls, params: Params) -> PolicyConfig:
        return from_mapping(cls, params.part("policy"), "policy")


def resolved_precision(config: PolicyConfig) -> PolicyConfig:
    """``config`` with ``bf16`` and ``embed_bf16`` decided for this CPU (``auto`` resolved): what
    a policy trains with and records, so that its evaluation embeds as its training did."""
    return replace(config, bf16=resolve_bf16(config.bf16), embed_bf16=resolve_bf16(config.embed_bf16))


def random_encoder_like(encoder: VisionTransformer, seed: int) -> VisionTransformer:
    """A fresh encoder of ``encoder``'s architecture and normalisation, weights drawn from ``seed``."""
    state = torch.get_rng_state()
    torch.manual_seed(seed)
    try:
        fresh = VisionTransformer(**encoder.arch)
    finally:
        torch.set_rng_state(state)
    fresh.set_normalisation(**encoder.normalisation)
    fresh.pool = encoder.pool
    return fresh


def embed_demos(policy: BCPolicy, images: np.ndarray, batch: int = 64) -> torch.Tensor:
    """(N, S, S, 3) uint8 -> (N, D) float32: the evaluation's own embedding of each frame."""
    out = [policy.embed_frozen(torch.from_numpy(np.ascontiguousarray(images[i : i + batch])).permute(0, 3, 1, 2))
           for i in range(0, len(images), batch)]
    return torch.cat(out)


#: Seed of the augmentations of :func:`embed_augmented_copies` (fixed, not the policy seed: every
#: seed of an encoder reads the same copies, so they are cached once, like the plain embedding).
COPIES_SEED = 0


def embed_augmented_copies(policy: BCPolicy, images: np.ndarray, copies: int, batch: int = 64) -> torch.Tensor:
    """(N, S, S, 3) uint8 -> (copies, N, D): each frame resized to the encoder's side, augmented as
    finetune mode augments (:func:`hrp_pipeline.policy.augment.augment`, ``COPIES_SEED``), embedded."""
    from hrp_pipeline.images import images_to_float, resize_square
    from hrp_pipeline.policy.augment import AugmentConfig, augment

    generator = torch.Generator().manual_seed(COPIES_SEED)
    out = []
    for _ in range(copies):
        rows = []
        for i in range(0, len(images), batch):
            x = torch.from_numpy(np.ascontiguousarray(images[i : i + batch])).permute(0, 3, 1, 2)
            x = augment(images_to_float(resize_square(x, policy.image_size)), generator, AugmentConfig())
            rows.append(policy.embed_frozen(x))
        out.append(torch.cat(rows))
    return torch.stack(out)


class EmbeddingCache:
    """Frozen-mode demo embeddings, one file per (encoder, task's demos, precision, code): every
    policy seed of an encoder embeds the same demos the same way, so seeds after the first read
    them (a study's 5 seeds embed each task's demos once per encoder, not 5 times). Keyed like the
    rollout cache (:mod:`hrp_pipeline.rollouts`): the encoder's and the demos' file contents, the
    embedding's precision, and :func:`~hrp_pipeline.hashing.code_fingerprint` (the sources this
    module imports, library versions and torch's CPU path). Written by rename; a damaged entry counts as
    none. A random-init encoder is never cached (it exists nowhere on disk, and each seed draws
    its own). ``hits`` counts the embeddings found (:func:`train_policies` adds its workers')."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.hits = 0

    def key(self, encoder_dir: Path, demos_task: Path, embed_bf16: bool, copies: int = 0) -> str:
        payload = {"code": code_fingerprint(__name__), "encoder": folder_fingerprint(str(encoder_dir)),
                   "demos": folder_fingerprint(str(demos_task)), "embed_bf16": bool(embed_bf16)}
        return json_sha256({**payload, "copies": copies} if copies else payload)  # 0: the keys of before

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.safetensors"

    def get(self, key: str) -> torch.Tensor | None:
        if not self.path(key).is_file():
            return None
        try:
            embedding = safetensors.torch.load_file(self.path(key))["embedding"]
        except Exception:  # noqa: BLE001  a damaged or foreign file: embed again and replace it
            return None
        self.hits += 1
        return embedding

    def put(self, key: str, embedding: torch.Tensor) -> None:
        self.path(key).parent.mkdir(parents=True, exist_ok=True)
        atomic.replace_atomically(self.path(key), lambda tmp: safetensors.torch.save_file(
            {"embedding": embedding.contiguous()}, tmp))

    def get_or_embed(self, key: str | None, embed: Callable[[], torch.Tensor]) -> torch.Tensor:
        """The embedding kept under ``key``, or ``embed()``'s, then kept (``key`` None: nothing is
        read or kept, as for a random-init encoder)."""
        found = self.get(key) if key else None
        if found is None:
            found = embed()
            if key:
                self.put(key, found)
        return found


#: The options of how the head reads an image embedding: only a row that reads one uses them.
IMAGE_HEAD_OPTIONS = ("embed_dropout", "embed_components")


def image_head_options(config: PolicyConfig, reference: str | None) -> dict[str, float | int]:
    """The :data:`IMAGE_HEAD_OPTIONS` a policy of ``reference`` trains with, as :class:`BCPolicy`
    keywords: ``config``'s for a row that reads an image embedding, 0 for one that reads none (no
    image, or the true pose)."""
    return {name: 0 if reference in WITHOUT_ENCODER else getattr(config, name) for name in IMAGE_HEAD_OPTIONS}


def batch_sampler(data: dict[str, torch.Tensor], batch_size: int,
                  variants: int = 0) -> Callable[[int, torch.Generator], dict[str, torch.Tensor]]:
    """``make_batch(step, generator)`` for :func:`train_loop`: ``batch_size`` rows of ``data``
    drawn with replacement, and the batch's augmentation seeds. ``variants`` > 0: ``data``'s
    embedding is ``(variants, N, D)`` (the plain one, then augmented copies), one of them drawn
    per row."""
    n = len(data[ACTION])

    def make_batch(step: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        index = torch.randint(0, n, (batch_size,), generator=generator)
        batch = {k: v[index] for k, v in data.items() if k != EMBEDDING or not variants}
        if variants:  # one of the frame's embeddings, plain or an augmented copy
            batch[EMBEDDING] = data[EMBEDDING][torch.randint(0, variants, (batch_size,), generator=generator), index]
        batch[AUG_SEED] = augment_seeds(batch_size, generator)
        return batch

    return make_batch


def run_train_policy(config: PolicyConfig, encoder_dir: Path, demos_dir: Path, task: str, out_dir: Path,
                     seed: int = 0, log=None, stop_at: int | None = None, reference: str | None = None,
                     cache: EmbeddingCache | None = None) -> dict:
    """Train the policy of (encoder, task) with ``seed`` (initialisation, batches, augmentation) and
    write ``out_dir`` (weights + metadata). ``reference`` (one of :data:`REFERENCES`): the
    proprio-only policy, or one on a random encoder of ``encoder_dir``'s architecture. ``cache``:
    where frozen-mode demo embeddings are kept across seeds (None: embed, keep nothing)."""
    if reference is not None and reference not in REFERENCES:
        raise ValueError(f"reference must be one of {', '.join(REFERENCES)}, got {reference!r}")
    torch.manual_seed(seed)
    config = resolved_precision(config)
    demos = zarr_stores.open_demos(zarr_stores.demos_path(demos_dir, task))
    images, proprio, actions = demos["images"][:], demos["proprio"][:], demos["actions"][:]
    encoder: VisionTransformer | None = None if reference in WITHOUT_ENCODER else load_encoder(encoder_dir, "native")
    if reference == "random":
        encoder = random_encoder_like(encoder, seed + RANDOM_ENCODER_SEED_OFFSET)
    finetune = config.encoder_mode == "finetune" and encoder is not None
    embed_dim = POSE_DIM if reference == "pose" else encoder.out_dim if encoder else 0
    policy = BCPolicy(embed_dim, proprio.shape[1], actions.shape[1], config.hidden,
                      config.dropout, config.modes, encoder=encoder, finetune_encoder=finetune,
                      augment=config.augment and finetune, embed_bf16=config.embed_bf16,
                      **image_head_options(config, reference))
    policy.fit_normaliser(proprio, actions)
    data = {PROPRIO: torch.from_numpy(proprio), ACTION: torch.from_numpy(actions)}
    if finetune:
        data[IMAGE] = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2)
    elif reference == "pose":
        data[EMBEDDING] = torch.from_numpy(pose_features(demos["states"][:]))
    elif encoder is not None:
        # Once per frame, cached for all steps; computed as act_batch() computes it at evaluation.
        # Embedding draws no random numbers, so a cached one leaves the training exactly as it was.
        def embedding(embed: Callable[[], torch.Tensor], copies: int = 0) -> torch.Tensor:
            if cache is None or reference is not None:
                return embed()
            return cache.get_or_embed(cache.key(encoder_dir, zarr_stores.demos_path(demos_dir, task),
                                                config.embed_bf16, copies), embed)

        data[EMBEDDING] = embedding(lambda: embed_demos(policy, images))
        policy.fit_projection(data[EMBEDDING])  # on the plain embedding, before any copies join it
        if config.frozen_copies:
            copies = embedding(lambda: embed_augmented_copies(policy, images, config.frozen_copies),
                               config.frozen_copies)
            data[EMBEDDING] = torch.cat([data[EMBEDDING][None], copies])  # (1 + copies, N, D): the plain one first
    n = len(actions)
    variants = 1 + config.frozen_copies if EMBEDDING in data and data[EMBEDDING].ndim == 3 else 0
    make_batch = batch_sampler(data, config.batch_size, variants)

    # fused: one kernel for all parameters (about a third of a frozen-mode step on the CPU otherwise).
    optimizer = torch.optim.Adam(policy.trainable_parameters(), lr=config.lr, weight_decay=config.weight_decay,
                                 fused=True)
    train_loop(policy, optimizer, make_batch, bc_loss,
               LoopConfig(config.steps, config.batch_size, seed, config.bf16 and finetune,
                          config.checkpoint_every, config.log_every),
               log=log, stop_at=stop_at)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # A frozen encoder is not copied into every policy: the metadata names it instead (a random
    # reference encoder exists nowhere else: it is saved next to the policy).
    state = {k: v.contiguous() for k, v in policy.state_dict().items() if finetune or not k.startswith("encoder.")}
    # Never into an existing file: a policy folder may hold read-only links into DVC's cache.
    atomic.replace_atomically(out / POLICY_WEIGHTS, lambda tmp: safetensors.torch.save_file(state, tmp))
    if reference == "random":
        save_native(encoder, out / RANDOM_ENCODER_DIR, source={"init": "random", "like": str(encoder_dir),
                                                                "seed": seed + RANDOM_ENCODER_SEED_OFFSET})
    # workers changes how the stage runs, not the policy: it is not part of the policy's record.
    # frozen_copies and the image-head options are recorded only when used (the latter: not by a
    # row without an image embedding): a policy without them keeps the record it had.
    unrecorded = ("workers", *(() if config.frozen_copies else ("frozen_copies",)),
                  *(name for name, value in image_head_options(config, reference).items() if not value))
    meta = {"task": task, "seed": seed, "encoder_dir": str(encoder_dir), "reference": reference,
            "config": result_fields(config, *unrecorded), "n_frames": n, "n_episodes": int(demos["episode_ends"].shape[0]),
            "embed_dim": embed_dim, "proprio_dim": int(proprio.shape[1]),
            "action_dim": int(actions.shape[1])}
    text = json.dumps(meta, indent=2) + "\n"
    atomic.replace_atomically(out / POLICY_METADATA, lambda tmp: tmp.write_text(text))
    return meta


def _train_one(job: tuple) -> tuple[dict, int]:
    """One task of :func:`train_policies` (module level: runs in a worker process): its metadata,
    and how many demo embeddings it found in the embedding cache (0 or 1)."""
    from hrp_pipeline.training import DvcLiveLogger

    config, encoder_dir, demos_dir, task, out_dir, seed, reference, plots, cache_root = job
    cache = EmbeddingCache(Path(cache_root)) if cache_root else None
    if config.encoder_mode == "frozen" or reference in WITHOUT_ENCODER:
        # Only small MLP steps: one thread is as fast, and two spin badly on a busy machine
        # (measured under load: 24 ms vs 437 ms per step). Workers run one thread anyway.
        torch.set_num_threads(1)
    logger = DvcLiveLogger(Path(plots) if plots else None)
    try:
        meta = run_train_policy(config, Path(encoder_dir), Path(demos_dir), task, Path(out_dir), seed=seed,
                                log=logger, reference=reference, cache=cache)
    finally:
        logger.close()
    return meta, cache.hits if cache else 0


def check_policy_options(tasks: Sequence[str], reference: str | None, seed: int = 0) -> None:
    """A ConfigError unless ``tasks`` are distinct MetaWorld tasks, ``reference`` one of
    :data:`REFERENCES` (or None) and ``seed`` >= 0: the command's options, checked before work."""
    from hrp_pipeline.sim.metaworld_env import TASKS

    unknown = [t for t in tasks if t not in TASKS]
    if not tasks or len(set(tasks)) != len(tasks) or unknown:
        raise ConfigError(f"--task: tasks must be distinct names of {', '.join(TASKS)}, got {list(tasks)}")
    if reference is not None and reference not in REFERENCES:
        raise ConfigError(f"--reference must be one of {', '.join(REFERENCES)}, got {reference!r}")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")


def train_policies(config: PolicyConfig, encoder_dir: Path, demos_dir: Path, tasks: Sequence[str], out_dir: Path,
                   seed: int = 0, reference: str | None = None, plots: Path | None = None,
                   cache: EmbeddingCache | None = None) -> list[dict]:
    """The policy of every task in ``tasks`` on (encoder, ``seed``), written to ``out_dir/<task>``
    (loss curves to ``plots/<task>``), ``config.workers`` tasks at a time; the tasks' metadata,
    in the order of ``tasks``. ``cache``: the demo embeddings kept across seeds (None: none); its
    ``hits`` grows by the tasks whose embeddings came from it."""
    check_policy_options(tasks, reference, seed)
    # The inputs every worker will read, checked here, before any worker starts: one line each.
    for task in tasks:
        zarr_stores.open_demos(zarr_stores.demos_path(demos_dir, task))
    if reference not in WITHOUT_ENCODER:
        load_encoder(encoder_dir, "native")
    jobs = [(config, str(encoder_dir), str(demos_dir), task, str(Path(out_dir) / task), seed, reference,
             str(Path(plots) / task) if plots else None, str(cache.root) if cache else None) for task in tasks]
    name = reference or Path(encoder_dir).name
    if reference not in WITHOUT_ENCODER:
        resolved = resolved_precision(config)
        if config.encoder_mode == "frozen":
            announce(f"policies of {name}: frozen embedding", resolved.embed_bf16)
        else:
            announce(f"policies of {name}: fine-tuning", resolved.bf16)
    results = list(map_in_workers(_train_one, jobs, config.workers, f"policies of {name}, seed {seed}",
                                  unit="policy"))
    if cache is not None:
        cache.hits += sum(hits for _, hits in results)
    return [meta for meta, _ in results]


class PoseReference:
    """The ``pose`` reference policy as an agent of the evaluation harness: its embedding is the
    true object and goal pose of each observation's ``state`` (it renders nothing)."""

    needs_image = False

    def __init__(self, policy: BCPolicy) -> None:
        self.policy = policy

    def _with_pose(self, obs: dict) -> dict:
        return {**obs, EMBEDDING: pose_features(obs["state"])}

    def act_batch(self, observations: Sequence[dict], generators: Sequence, mode: str = "sample") -> np.ndarray:
        return self.policy.act_batch([self._with_pose(o) for o in observations], generators, mode)

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(seed)

    def act(self, obs: dict, generator=None, mode: str = "sample") -> np.ndarray:
        return self.policy.act(self._with_pose(obs), generator, mode)


def load_policy(policy_dir: Path, encoder_dir: Path | None = None) -> BCPolicy | PoseReference:
    """A trained policy with its encoder, ready to ``act`` (a reference policy brings its own, or
    none; the ``pose`` reference reads the pose from the observation's state)."""
    policy_dir = Path(policy_dir)
    meta = contract.read_json(policy_dir / POLICY_METADATA)
    config = PolicyConfig(**{"embed_bf16": False, **meta["config"], "hidden": tuple(meta["config"]["hidden"])})
    reference = meta.get("reference")
    if reference in WITHOUT_ENCODER:
        encoder = None
    elif reference == "random":
        encoder = load_encoder(policy_dir / RANDOM_ENCODER_DIR, "native")
    else:
        encoder = load_encoder(encoder_dir or meta["encoder_dir"], "native")
    if encoder is not None and encoder.out_dim != meta["embed_dim"]:
        raise CheckpointError(f"{policy_dir} was trained on a {meta['embed_dim']}-wide embedding, but its encoder "
                              f"{encoder_dir or meta['encoder_dir']} gives {encoder.out_dim} (another pooling or "
                              f"architecture since): re-train the policy (dvc repro)")
    finetune = config.encoder_mode == "finetune" and encoder is not None
    policy = BCPolicy(meta["embed_dim"], meta["proprio_dim"], meta["action_dim"], config.hidden, config.dropout,
                      config.modes, encoder=encoder, finetune_encoder=finetune, augment=False,
                      embed_bf16=config.embed_bf16, embed_components=config.embed_components)
    try:
        state = safetensors.torch.load_file(policy_dir / POLICY_WEIGHTS)
    except (safetensors.SafetensorError, OSError) as err:
        raise contract.DamagedStoreError.of(policy_dir / POLICY_WEIGHTS, err) from err
    missing, unexpected = policy.load_state_dict(state, strict=False)
    assert not unexpected, unexpected
    assert all(k.startswith("encoder.") for k in missing) and (finetune is False or not missing), missing
    policy.eval()
    return PoseReference(policy) if reference == "pose" else policy
