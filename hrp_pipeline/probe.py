"""The ``probe`` stage: what a frozen embedding knows about where things are.

For each encoder and task, the demo frames are embedded exactly as the policy embeds them
(:meth:`BCPolicy.embed_frozen`, with the precision ``policy.embed_bf16`` resolves to), and a
ridge regression reads three positions out of the embedding: the **object** (MetaWorld's first
object), the **goal** and the **hand** (end effector), each xyz from the frame's MuJoCo state
(:mod:`hrp_pipeline.sim.state`). Cross-validated by episode: :class:`~sklearn.model_selection.GroupKFold`
over the demos, so frames of one episode are never both fitted and scored (neighbouring frames
are nearly the same picture; a split by frame would score memory, not knowledge). The ridge
penalty is chosen inside each training split, again by episode (nested), per target.

Score: the cross-validated R^2 of each target, ``1 - SSE / SST`` over x, y and z together, with
every frame predicted by the fold that did not see its episode (``None`` where the target does
not vary over the demos). 1: the embedding says exactly where the thing is; 0: no better than
the mean position; below 0: worse. Beside ``base`` and ``hrp``, the control ``random`` (a
random-init encoder of the base's architecture) says what an embedding of no learned features
scores, since a random ViT still carries some of where bright patches are.

What it cannot show: a linear read-out is a lower bound on what the embedding holds, and the
policy's MLP may use what a linear probe misses (or fail to use what it finds).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Annotated, Callable, ClassVar

import numpy as np

from hrp_pipeline.config import Check, Params, at_least, from_mapping, section
from hrp_pipeline.sim.state import PROBE_TARGETS as TARGETS
from hrp_pipeline.sim.state import probe_targets

MIN_EPISODES = 3  # folds by episode need at least this many demos
RANDOM_PROBE_SEED = 0  # the control encoder's weights: random_encoder_like(base, this + the policies' offset)


@section
class ProbeConfig:
    folds: Annotated[int, at_least(2)] = 5  # episode folds (at most the number of demos)
    #: ridge penalties tried
    alphas: Annotated[tuple[float, ...], Check(lambda a: bool(a) and min(a) > 0, "must be positive")] = (
        0.1, 1.0, 10.0, 100.0, 1000.0, 10000.0)
    frame_stride: Annotated[int, at_least(1)] = 4  # every n-th demo frame (neighbours are nearly the same picture)

    PARAMS: ClassVar[tuple[str, ...]] = ("probe", "policy.embed_bf16", "sim.tasks")

    @classmethod
    def from_params(cls, params: Params) -> ProbeConfig:
        return from_mapping(cls, params.part("probe"), "probe")


def _ridge_predictions(x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray,
                       alphas: tuple[float, ...]) -> list[np.ndarray]:
    """The test predictions of one ridge fit per alpha (with an intercept; features standardised
    on the training rows), from one eigendecomposition per split: of the Gram matrix ``A A^T =
    U diag(l) U^T`` of the centred training rows where they are fewer than the columns (the
    probe's case: about 250 frames a task against 1,152 numbers), the penalty ``alpha`` then
    predicting ``B A^T U diag(1 / (l + alpha)) U^T y``; else of ``A^T A = V diag(l) V^T``, predicting
    ``B V diag(1 / (l + alpha)) V^T A^T y``. That is what :class:`sklearn.linear_model.Ridge`
    fits, to rounding (tests/test_probe.py), with two small products per alpha instead of a fit."""
    mean, std = x_train.mean(0), x_train.std(0)
    std = np.where(std < 1e-8, 1.0, std)
    a, b = (x_train - mean) / std, (x_test - mean) / std
    a_mean, y_mean = a.mean(0), y_train.mean(0)
    a, b, y = a - a_mean, b - a_mean, y_train - y_mean
    if len(a) <= a.shape[1]:  # dual
        eigenvalues, u = np.linalg.eigh(a @ a.T)
        right, left = u.T @ y, (b @ a.T) @ u
    else:  # primal
        eigenvalues, v = np.linalg.eigh(a.T @ a)
        right, left = v.T @ (a.T @ y), b @ v
    return [left @ (right / (eigenvalues + alpha)[:, None]) + y_mean for alpha in alphas]


def cross_validated_r2(features: np.ndarray, targets: dict[str, np.ndarray], groups: np.ndarray,
                       config: ProbeConfig = ProbeConfig()) -> dict[str, float | None]:
    """Cross-validated R^2 per target (module docstring): outer folds by ``groups`` (episodes),
    the penalty of each target chosen by inner folds of the training episodes."""
    from sklearn.model_selection import GroupKFold

    features = np.asarray(features, np.float64)
    n_groups = len(np.unique(groups))
    if n_groups < MIN_EPISODES:
        raise ValueError(f"the probe needs at least {MIN_EPISODES} episodes to fold by episode, got {n_groups}")
    y = np.concatenate([targets[t] for t in TARGETS], axis=1)  # (N, 9): x, y, z per target
    columns = {t: slice(3 * i, 3 * i + 3) for i, t in enumerate(TARGETS)}
    predicted = np.zeros_like(y)
    outer = GroupKFold(n_splits=min(config.folds, n_groups))
    for train, test in outer.split(features, y, groups):
        inner_groups = groups[train]
        inner = GroupKFold(n_splits=min(config.folds, len(np.unique(inner_groups))))
        sse = np.zeros((len(config.alphas), y.shape[1]))
        for fit, held in inner.split(features[train], y[train], inner_groups):
            for i, pred in enumerate(_ridge_predictions(features[train][fit], y[train][fit], features[train][held],
                                                        config.alphas)):
                sse[i] += ((y[train][held] - pred) ** 2).sum(0)
        fits = _ridge_predictions(features[train], y[train], features[test], config.alphas)
        for target, cols in columns.items():
            best = int(np.argmin(sse[:, cols].sum(1)))
            predicted[test, cols] = fits[best][:, cols]
    scores: dict[str, float | None] = {}
    for target, cols in columns.items():
        sst = ((y[:, cols] - y[:, cols].mean(0)) ** 2).sum()
        sse_total = ((y[:, cols] - predicted[:, cols]) ** 2).sum()
        scores[target] = round(float(1 - sse_total / sst), 4) if sst > 1e-12 else None
    return scores


@dataclasses.dataclass(frozen=True)
class ProbedDemos:
    """The probed frames of one task's demos (every ``frame_stride``-th), with their episodes and
    targets; ``frames`` None where there are too few demos to fold by episode."""

    name: str
    frames: np.ndarray | None
    groups: np.ndarray
    targets: dict[str, np.ndarray]


def probed_demos(demos_path: Path, config: ProbeConfig) -> ProbedDemos:
    """Read what the probe needs of one task's demos (only the probed frames)."""
    from hrp_pipeline import zarr_stores

    demos = zarr_stores.open_demos(demos_path)
    rows = np.arange(0, demos["actions"].shape[0], config.frame_stride)
    groups = zarr_stores.episode_of_rows(demos["episode_ends"][:])[rows]
    if len(np.unique(groups)) < MIN_EPISODES:
        return ProbedDemos(demos_path.name, None, groups, {})
    return ProbedDemos(demos_path.name, demos["images"].oindex[rows], groups,
                       probe_targets(demos["states"].oindex[rows]))


def probe_task(embed, demos: ProbedDemos, config: ProbeConfig) -> dict[str, float | None]:
    """R^2 per target on one task's demos (:func:`probed_demos`); ``embed`` maps ``(N, S, S, 3)``
    uint8 frames to ``(N, D)``."""
    if demos.frames is None:
        # Too few demos to hold one out by episode (a tiny test config): no score, said so.
        print(f"probe: {demos.name} has {len(np.unique(demos.groups))} demos, fewer than {MIN_EPISODES}: "
              f"no R^2 (sim.demos_per_task >= {MIN_EPISODES} to probe)", file=sys.stderr)
        return {target: None for target in TARGETS}
    return cross_validated_r2(embed(demos.frames), demos.targets, demos.groups, config)


def _mean_row(rows: list[dict[str, float | None]]) -> dict[str, float | None]:
    out = {}
    for target in TARGETS:
        values = [r[target] for r in rows if r[target] is not None]
        out[target] = round(float(np.mean(values)), 4) if values else None
    return out


def embedders(encoders: dict[str, Path], embed_bf16: bool) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
    """``name -> embed`` for every native encoder dir of ``encoders`` and the ``random`` control of
    the first one's architecture: ``embed`` maps ``(N, S, S, 3)`` uint8 frames to ``(N, D)`` as the
    frozen-mode policy embeds them (``embed_bf16``: bfloat16 weights, as resolved)."""
    from hrp_pipeline.encoders.checkpoints import load_encoder
    from hrp_pipeline.policy.policy import BCPolicy
    from hrp_pipeline.policy.train import RANDOM_ENCODER_SEED_OFFSET, embed_demos, random_encoder_like

    loaded = {name: load_encoder(Path(path), "native") for name, path in encoders.items()}
    first = next(iter(loaded.values()))
    loaded["random"] = random_encoder_like(first, RANDOM_PROBE_SEED + RANDOM_ENCODER_SEED_OFFSET)
    out = {}
    for name, encoder in loaded.items():
        policy = BCPolicy(encoder.out_dim, 4, 4, encoder=encoder, embed_bf16=embed_bf16)

        def embed(images: np.ndarray, policy=policy) -> np.ndarray:
            return embed_demos(policy, images).numpy()

        out[name] = embed
    return out


def run_probe(config: ProbeConfig, encoders: dict[str, Path], demos_dir: Path, tasks: list[str], out_path: Path,
              embed_bf16: bool | str = "auto") -> dict:
    """Probe every encoder (``name -> native encoder dir``; plus the ``random`` control of the
    first one's architecture) on every task; write ``out_path`` as ``{encoder: {task: {target:
    R^2}, "average": {target: mean over tasks}}}`` and return it."""
    from tqdm import tqdm

    from hrp_pipeline import atomic, zarr_stores
    from hrp_pipeline.precision import announce, resolve_bf16

    bf16 = resolve_bf16(embed_bf16)
    announce("probe: embedding", bf16)
    embeds = embedders(encoders, bf16)
    for task in tasks:  # every task's demos are there and readable, before the first embedding
        zarr_stores.open_demos(zarr_stores.demos_path(demos_dir, task))
    table: dict[str, dict] = {name: {} for name in embeds}
    with tqdm(total=len(embeds) * len(tasks), desc="probe: ridge read-outs", unit="task") as bar:
        for task in tasks:  # a task's frames are read once for every encoder
            demos = probed_demos(zarr_stores.demos_path(demos_dir, task), config)
            for name, embed in embeds.items():
                table[name][task] = probe_task(embed, demos, config)
                bar.update()
    for name in embeds:
        table[name]["average"] = _mean_row([table[name][t] for t in tasks])
    atomic.write_json(out_path, table)
    return table


def format_probe(table: dict, tasks: list[str]) -> str:
    """The probe's R^2 as text: one line per (encoder, target), ``tasks`` as columns, then their
    average (recomputed over these tasks, so that a table shown for some of the probe's tasks
    averages what it shows)."""
    short = [t.removesuffix("-v3") for t in tasks]
    width = max(10, *(len(s) for s in short))
    lines = ["probe R^2      " + "  ".join(f"{s:>{width}}" for s in short) + f"  {'average':>{width}}"]
    for name, row in table.items():
        missing = [t for t in tasks if t not in row]
        if missing:
            raise ValueError(f"the probe has no {name!r} row for {', '.join(missing)} (its tasks: "
                             f"{', '.join(t for t in row if t != 'average')}): give the --probe of these rollouts' run")
        shown = {**{t: row[t] for t in tasks}, "average": _mean_row([row[t] for t in tasks])}
        for target in TARGETS:
            cells = ["-" if shown[k][target] is None else f"{shown[k][target]:+.2f}" for k in [*tasks, "average"]]
            lines.append(f"{name:<7} {target:<6} " + "  ".join(f"{c:>{width}}" for c in cells))
    return "\n".join(lines)
