"""The ``base_encoder`` and ``pretrain`` stages: build or train an encoder, save it natively."""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import asdict, replace
from pathlib import Path

import torch
import torch.nn.functional as F
from tqdm import tqdm

from hrp_pipeline import atomic, contract

from hrp_pipeline.config import result_fields
from hrp_pipeline.data import load_clips
from hrp_pipeline.encoders.checkpoints import load_encoder, save_native
from hrp_pipeline.encoders.vit import VisionTransformer, vit
from hrp_pipeline.hashing import code_fingerprint, file_sha256, json_sha256
from hrp_pipeline.images import resize_square
from hrp_pipeline.precision import announce, precision_name, resolve_bf16
from hrp_pipeline.pretrain.config import EncoderConfig, PretrainConfig
from hrp_pipeline.pretrain.dataset import AffordanceDataset, PrefetchedBatches, batch_source, read_frames
from hrp_pipeline.pretrain.hrp import AffordanceHeads, HRPModel, hrp_loss, select_trainable
from hrp_pipeline.pretrain.mae import MAE, random_masking, warmup_cosine
from hrp_pipeline.training import Distributed, DvcLiveLogger, LoopConfig, ensure_plots_dir, step_generator, train_loop

TRAIN_CACHE = Path(".cache/train")  # resumable checkpoints, outside every DVC output


def file_digest(paths: list[Path]) -> str:
    """One hash over several files (names and contents)."""
    digest = hashlib.sha256()
    for path in sorted(paths):
        digest.update(f"{Path(path).name}:{file_sha256(path)}".encode())
    return digest.hexdigest()


def run_key(kind: str, config: dict, inputs: str) -> str:
    """Names a training run: the same config on the same inputs, trained by the same code, resumes
    the same checkpoint. The code is :func:`code_fingerprint`'s (the source this module imports,
    the libraries' versions, torch's CPU path): after an edit a run starts over instead of
    resuming, or finishing at once from, a checkpoint that other code wrote."""
    return json_sha256({"kind": kind, "config": config, "inputs": inputs, "code": code_fingerprint(__name__)})[:16]


def _resolve_precision(config, what: str, dist: Distributed):
    """``config`` with its ``bf16`` decided for this device (the run key then names the precision
    that ran, not "auto"), and that precision's name; the main process prints it."""
    bf16 = resolve_bf16(config.bf16, dist.device)
    precision = announce(what, bf16, dist.device) if dist.is_main else precision_name(bf16)
    return replace(config, bf16=bf16), precision


# ---------------------------------------------------------------------------------------------
# base_encoder
# ---------------------------------------------------------------------------------------------
class FrameBatches:
    """Random frames of the ingested clips with MAE's augmentation (random resized crop + flip)."""

    def __init__(self, clips_dir: Path, image_size: int, batch_size: int, min_scale: float) -> None:
        self.frames = batch_source(load_clips(clips_dir))
        self.image_size, self.batch_size, self.min_scale = image_size, batch_size, min_scale

    def __call__(self, step: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        n, h, w, _ = self.frames.shape
        index = torch.randint(0, n, (self.batch_size,), generator=generator)
        crops = []
        for frame in read_frames(self.frames, index.tolist()):  # one batched read, then crop by crop
            frame = torch.from_numpy(frame).permute(2, 0, 1).float() / 255
            scale = self.min_scale + (1 - self.min_scale) * torch.rand((), generator=generator).item()
            ch, cw = max(1, round(h * scale ** 0.5)), max(1, round(w * scale ** 0.5))
            y = int(torch.randint(0, h - ch + 1, (), generator=generator))
            x = int(torch.randint(0, w - cw + 1, (), generator=generator))
            crop = resize_square(frame[None, :, y : y + ch, x : x + cw], self.image_size)[0]
            if torch.rand((), generator=generator).item() < 0.5:
                crop = crop.flip(-1)
            crops.append(crop)
        return {"pixels": torch.stack(crops).clamp(0, 1), "noise_seed": torch.randint(0, 2**31 - 1, (self.batch_size,),
                                                                                        generator=generator)}


def _mae_loss(mask_ratio: float):
    def loss(model, batch):
        pixels = batch["pixels"]
        inner = model.module if hasattr(model, "module") else model
        images = inner.encoder.normalise(pixels)
        # The masking of each row is seeded by the row itself, so a data-parallel split of the
        # batch masks every image exactly as a single process would.
        keeps, masks = zip(*(random_masking(inner.encoder.num_patches, 1, mask_ratio,
                                            torch.Generator().manual_seed(int(s))) for s in batch["noise_seed"]))
        value = model(images, torch.cat(keeps), torch.cat(masks).to(pixels.device), pixels)
        return value, {"mae": float(value.detach())}
    return loss


def run_base_encoder(config: EncoderConfig, clips_dir: Path, out_dir: Path, base_dir: Path = Path("."),
                     plots_dir: Path | None = None, cache_root: Path | None = None,
                     stop_at: int | None = None) -> dict:
    """Write the base encoder to ``out_dir`` (native format); returns its metadata ``source``."""
    torch.manual_seed(config.seed)
    if config.init == "checkpoint":
        path = Path(config.checkpoint)
        path = path if path.is_absolute() else Path(base_dir) / path
        encoder = load_encoder(path, config.format, image_size=config.image_size)
        source = {"init": "checkpoint", "format": config.format, "checkpoint": str(config.checkpoint),
                  "sha256": file_digest([path]) if path.is_file() else None}
    else:
        encoder = vit(config.arch, image_size=config.image_size)
        source = {"init": config.init, "arch": config.arch, "seed": config.seed}
        if config.init == "mae":
            store = load_clips(clips_dir)  # checked before any work: named when missing or damaged
            inputs = file_digest([store.layout.manifest])
            source.update(mae=asdict(config.mae), clips_manifest_sha256=inputs)
            source["precision"] = train_mae(encoder, config, clips_dir, plots_dir,
                                            cache_root or Path(base_dir) / TRAIN_CACHE, inputs, stop_at)
    encoder.pool = config.pool  # what HRP's heads and the policies read (not a weight: MAE trains the tokens)
    source["pool"] = config.pool
    if plots_dir is not None and Distributed.from_env().is_main:
        ensure_plots_dir(plots_dir)
    if Distributed.from_env().is_main:  # under torchrun, one rank writes the result
        save_native(encoder, out_dir, source=source)
    return source


def train_mae(encoder: VisionTransformer, config: EncoderConfig, clips_dir: Path, plots_dir: Path | None,
              cache_root: Path, inputs: str, stop_at: int | None = None) -> str:
    """MAE pre-training of ``encoder`` in place; returns the precision it ran in (``float32`` or
    ``bfloat16``: ``encoder.bf16`` resolved for this device)."""
    m = config.mae
    dist = Distributed.from_env()
    config, precision = _resolve_precision(config, "base_encoder: MAE pre-training", dist)
    model = MAE(encoder, m.decoder_dim, m.decoder_depth, m.decoder_heads, m.norm_pix_loss).to(dist.device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=m.lr, betas=(0.9, 0.95), weight_decay=m.weight_decay)
    checkpoint = cache_root / f"mae-{run_key('mae', asdict(config), inputs)}.pt"
    logger = DvcLiveLogger(plots_dir if dist.is_main else None)
    bar = tqdm(total=m.steps, desc="base_encoder: MAE pre-training", unit="step", disable=not dist.is_main)
    train_loop(model, optimizer, FrameBatches(clips_dir, config.image_size, m.batch_size, m.min_crop_scale),
               _mae_loss(m.mask_ratio), LoopConfig(m.steps, m.batch_size, config.seed, config.bf16,
                                                   m.checkpoint_every, m.log_every),
               checkpoint=checkpoint, log=logger, dist=dist,
               lr_at=lambda step: warmup_cosine(step, m.steps, m.warmup_steps, m.lr),
               stop_at=stop_at, progress=lambda step: bar.update(step - bar.n))
    bar.close()
    logger.close()
    return precision


# ---------------------------------------------------------------------------------------------
# pretrain (HRP)
# ---------------------------------------------------------------------------------------------
def label_indices(step: int, n: int, batch_size: int, seed: int) -> list[int]:
    """The label rows of step ``step``: LabelBatches' first draw from the loop's step generator."""
    return torch.randint(0, n, (batch_size,), generator=step_generator(seed, step)).tolist()


class LabelBatches:
    """Random label rows with their frames; photometric augmentation (brightness, contrast, blur).

    ``workers`` > 0 (``pretrain.loader_workers``): that many processes read the frames of the next
    steps' batches while the model trains (:class:`PrefetchedBatches`; the rows of a step come
    from the loop's step generator, so they are known ahead); the batches are the same as with 0.
    """

    def __init__(self, dataset: AffordanceDataset, batch_size: int, augment: bool, workers: int = 0,
                 seed: int = 0, steps: int = 0) -> None:
        self.dataset, self.batch_size, self.augment = dataset, batch_size, augment
        self.prefetch = None
        if workers > 0:
            indices_at = functools.partial(label_indices, n=len(dataset), batch_size=batch_size, seed=seed)
            self.prefetch = PrefetchedBatches(dataset, indices_at, stop=steps, workers=workers)

    def __call__(self, step: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        index = torch.randint(0, len(self.dataset), (self.batch_size,), generator=generator)
        # One read for the whole batch (the stacked items), here or ahead in a worker.
        batch = self.dataset.batch(index) if self.prefetch is None else self.prefetch.get(step, index)
        if self.augment:
            image = batch["image"]
            b = image.shape[0]
            brightness = 1 + 0.4 * (torch.rand(b, 1, 1, 1, generator=generator) - 0.5)
            contrast = 1 + 0.4 * (torch.rand(b, 1, 1, 1, generator=generator) - 0.5)
            mean = image.mean(dim=(1, 2, 3), keepdim=True)
            image = ((image - mean) * contrast + mean) * brightness
            blur = torch.rand(b, generator=generator) < 0.5
            if blur.any():
                kernel = torch.tensor([1.0, 2.0, 1.0]) / 4
                kernel2d = (kernel[:, None] * kernel[None, :]).expand(3, 1, 3, 3)
                image[blur] = F.conv2d(F.pad(image[blur], (1, 1, 1, 1), mode="replicate"), kernel2d, groups=3)
            batch["image"] = image.clamp(0, 1)
        return batch


def _hrp_loss(lambdas):
    def loss(model, batch):
        inner = model.module if hasattr(model, "module") else model
        pred = model(inner.encoder.normalise(batch["image"]))
        return hrp_loss({k: v.float() for k, v in pred.items()}, batch, lambdas)
    return loss


def run_pretrain(config: PretrainConfig, base_dir_model: Path, labels_dir: Path, clips_dir: Path, out_dir: Path,
                 plots_dir: Path | None = None, cache_root: Path = TRAIN_CACHE, stop_at: int | None = None) -> dict:
    """HRP fine-tuning of the base encoder on the affordance labels; writes ``out_dir`` (native)."""
    torch.manual_seed(config.seed)
    dist = Distributed.from_env()
    config, precision = _resolve_precision(config, "pretrain: HRP fine-tuning", dist)
    encoder = load_encoder(base_dir_model, "native")
    image_size = config.image_size or encoder.image_size
    dataset = AffordanceDataset(labels_dir, clips_dir, image_size=image_size)
    contact_modes = dataset.labels["contact"].shape[1] // 2
    model = HRPModel(encoder, AffordanceHeads(encoder.out_dim, contact_modes, config.head_hidden)).to(dist.device)
    trainable = select_trainable(model, config.finetune_scheme)
    optimizer = torch.optim.Adam([*trainable, *model.heads.parameters()], lr=config.lr)
    inputs = file_digest([*Path(base_dir_model).glob("encoder.*"), *contract.LabelsLayout(Path(labels_dir)).shards()])
    # loader_workers changes how the batches are read, not what they are: the same run either way.
    checkpoint = Path(cache_root) / f"hrp-{run_key('hrp', result_fields(config, 'loader_workers'), inputs)}.pt"
    logger = DvcLiveLogger(plots_dir if dist.is_main else None)
    bar = tqdm(total=config.steps, desc="pretrain: HRP fine-tuning", unit="step", disable=not dist.is_main)
    batches = LabelBatches(dataset, config.batch_size, config.augment, config.loader_workers, config.seed, config.steps)
    train_loop(model, optimizer, batches, _hrp_loss(config.lambdas),
               LoopConfig(config.steps, config.batch_size, config.seed, config.bf16, config.checkpoint_every,
                          config.log_every),
               checkpoint=checkpoint, log=logger, dist=dist, stop_at=stop_at,
               progress=lambda step: bar.update(step - bar.n))
    if batches.prefetch is not None:
        batches.prefetch.close()
    bar.close()
    logger.close()
    source = {"init": "hrp", "base": json.loads((Path(base_dir_model) / "encoder.json").read_text()).get("source"),
              "inputs_sha256": inputs, "finetune_scheme": config.finetune_scheme,
              "lambdas": asdict(config.lambdas), "steps": config.steps, "precision": precision}
    if dist.is_main:
        save_native(model.encoder, out_dir, source=source)
        out = Path(out_dir)
        import safetensors.torch

        heads = {k: v.contiguous() for k, v in model.heads.state_dict().items()}
        atomic.replace_atomically(out / "heads.safetensors", lambda tmp: safetensors.torch.save_file(heads, tmp))
    dist.barrier()
    return source
