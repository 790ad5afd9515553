"""One training loop for every trainer of the project (MAE pre-training, HRP fine-tuning).

What it gives each trainer:

- **Seeded, resumable batches**: the global batch of step ``s`` is drawn by ``make_batch(step,
  generator)`` with a generator seeded from ``(seed, s)``, so a run killed after its last
  checkpoint and resumed redoes exactly the same steps, and every rank of a distributed run
  knows the global batch without communication.
- **Data-parallel**: under ``torchrun`` (``WORLD_SIZE > 1``) the model is wrapped in DDP (gloo on
  the CPU, nccl on GPUs) and rank ``r`` trains on rows ``r::world`` of the global batch; with a
  loss that is a mean over the rows, the averaged gradients equal one process's on the global
  batch.
- **Checkpoints** (model, optimizer, step, and the values logged so far) written atomically
  every ``checkpoint_every`` steps to a path outside the DVC outputs; a run that finds one
  resumes from it and first logs again what was logged up to it, so that its curves are whole
  (a rerun that finds a finished run's checkpoint writes the whole curve, not an empty one); a
  checkpoint without that record (written before it was kept) is not resumed.
- **bf16 autocast** where asked (CPUs with AMX, GPUs), losses computed in fp32.
- **Logging** of every loss term through a callback (dvclive in the stages).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as torch_dist
from torch import nn

Batch = dict[str, torch.Tensor]


@dataclass(frozen=True)
class LoopConfig:
    steps: int
    batch_size: int  # global batch (all ranks together)
    seed: int = 0
    bf16: bool = False
    checkpoint_every: int = 50
    log_every: int = 10

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class Distributed:
    """Where this process stands in a (possibly single-process) run."""

    rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> Distributed:
        """Single process, or the process group torchrun describes (initialised here)."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world == 1:
            return cls(device=torch.device("cuda" if torch.cuda.is_available() else "cpu"))
        rank = int(os.environ["RANK"])
        if torch.cuda.is_available():
            local = int(os.environ.get("LOCAL_RANK", "0"))
            torch.cuda.set_device(local)
            device, backend = torch.device("cuda", local), "nccl"
        else:
            device, backend = torch.device("cpu"), "gloo"
        if not torch_dist.is_initialized():
            torch_dist.init_process_group(backend=backend)
        return cls(rank=rank, world_size=world, device=device)

    def barrier(self) -> None:
        if self.world_size > 1:
            torch_dist.barrier()


def step_generator(seed: int, step: int) -> torch.Generator:
    """The random stream of one step: the same for every rank and every (re)run."""
    return torch.Generator().manual_seed((seed * 1_000_003 + step) % (2**63 - 1))


def _save(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def train_loop(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    make_batch: Callable[[int, torch.Generator], Batch],
    loss_fn: Callable[[nn.Module, Batch], tuple[torch.Tensor, dict[str, float]]],
    loop: LoopConfig,
    checkpoint: Path | None = None,
    log: Callable[[int, dict[str, float]], None] | None = None,
    dist: Distributed = Distributed(),
    lr_at: Callable[[int], float] | None = None,
    stop_at: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> int:
    """Train ``model`` for ``loop.steps`` steps (resuming from ``checkpoint``); returns the last step.

    ``loss_fn(model, batch)`` returns the loss (a mean over the batch rows) and the per-term
    values to log. ``lr_at(step)`` sets every param group's learning rate before each step.
    ``stop_at`` ends the run early without a final checkpoint, as a kill would (for tests).
    """
    start, logged = 0, []
    state = torch.load(checkpoint, map_location=dist.device, weights_only=True) if (
        checkpoint is not None and checkpoint.exists()) else None
    # A checkpoint written before checkpoints kept what was logged cannot give the whole curve
    # (a resumed finished run would log nothing, and dvclive would write no curve for DVC to
    # track): the run starts over instead, to the same result.
    if state is not None and "logged" in state:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        start, logged = int(state["step"]), list(state["logged"])
        if log is not None and dist.is_main:
            for step, values in logged:
                log(int(step), dict(values))
    trained = model
    if dist.world_size > 1:
        trained = nn.parallel.DistributedDataParallel(model, device_ids=None if dist.device.type == "cpu" else [dist.device])
    model.train()
    step = start
    for step in range(start + 1, loop.steps + 1):
        if stop_at is not None and step > stop_at:
            return step - 1
        batch = make_batch(step, step_generator(loop.seed, step))
        batch = {k: v[dist.rank :: dist.world_size].to(dist.device) for k, v in batch.items()}
        if lr_at is not None:
            for group in optimizer.param_groups:
                group["lr"] = lr_at(step)
        optimizer.zero_grad(set_to_none=True)
        with torch.autocast(device_type=dist.device.type, dtype=torch.bfloat16) if loop.bf16 else nullcontext():
            loss, terms = loss_fn(trained, batch)
        loss.backward()
        optimizer.step()
        if step % loop.log_every == 0 or step == loop.steps:
            logged.append((step, {"loss": float(loss.detach()), **terms}))
            if log is not None and dist.is_main:
                log(*logged[-1])
        if progress is not None:
            progress(step)
        if checkpoint is not None and dist.is_main and (step % loop.checkpoint_every == 0 or step == loop.steps):
            _save(checkpoint, {"step": step, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                               "logged": logged})
        if checkpoint is not None and step % loop.checkpoint_every == 0:
            dist.barrier()  # no rank runs ahead of a checkpoint it might have to resume from
    return step


def ensure_plots_dir(directory: Path) -> Path:
    """The curves folder dvc.yaml declares (dvclive's ``plots/metrics``), even when a run logs
    nothing: a checkpoint or random init, or a run found complete in the training cache."""
    path = Path(directory) / "plots" / "metrics"
    path.mkdir(parents=True, exist_ok=True)
    return path


class DvcLiveLogger:
    """Per-term training curves for `dvc plots` (main process only)."""

    def __init__(self, directory: Path | None) -> None:
        self.live = None
        if directory is not None:
            from dvclive import Live

            ensure_plots_dir(directory)

            # Always a fresh curve: a resumed train_loop logs again what its checkpoint had logged.
            self.live = Live(dir=str(directory), resume=False, save_dvc_exp=False, dvcyaml=None, report=None)

    def __call__(self, step: int, values: dict[str, float]) -> None:
        if self.live is None:
            return
        self.live.step = step
        for name, value in values.items():
            self.live.log_metric(f"train/{name}", value)
        self.live.make_summary()

    def close(self) -> None:
        if self.live is not None:
            self.live.end()
