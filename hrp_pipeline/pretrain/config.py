"""Typed params of the ``base_encoder`` and ``pretrain`` stages."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from hrp_pipeline.config import from_mapping
from hrp_pipeline.encoders.checkpoints import FORMATS
from hrp_pipeline.encoders.vit import POOLS, VIT_SIZES
from hrp_pipeline.precision import AUTO, check_bf16
from hrp_pipeline.pretrain.hrp import FINETUNE_SCHEMES, Lambdas

INITS = ("mae", "random", "checkpoint")


@dataclass(frozen=True)
class MAEConfig:
    steps: int = 300
    batch_size: int = 32
    lr: float = 5e-4  # peak AdamW learning rate (absolute, not scaled by the batch size)
    warmup_steps: int = 20
    weight_decay: float = 0.05
    mask_ratio: float = 0.75
    decoder_dim: int = 128
    decoder_depth: int = 2
    decoder_heads: int = 4
    norm_pix_loss: bool = True
    min_crop_scale: float = 0.5  # random resized crop scale range [min, 1], plus horizontal flips
    checkpoint_every: int = 50
    log_every: int = 10

    def __post_init__(self) -> None:
        if not 0 < self.mask_ratio < 1:
            raise ValueError(f"mask_ratio must be in (0, 1), got {self.mask_ratio}")
        if not 0 < self.min_crop_scale <= 1:
            raise ValueError(f"min_crop_scale must be in (0, 1], got {self.min_crop_scale}")
        for name in ("steps", "batch_size", "decoder_dim", "decoder_depth", "decoder_heads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class EncoderConfig:
    init: str = "mae"  # mae | random | checkpoint
    arch: str = "tiny"  # tiny | small | base (ViT-*/16), for mae and random
    image_size: int = 112
    checkpoint: str = ""  # for init: checkpoint, a public checkpoint file
    format: str = ""  # its layout: mae | vc1 | mvp | dino | hrp | clip | timm | hf | native
    seed: int = 0
    bf16: bool | str = AUTO  # auto | true | false (hrp_pipeline.precision)
    pool: str = "grid2"  # how the embedding is read from the final tokens: cls | mean | grid2 (encoders.vit.POOLS)
    mae: MAEConfig = field(default_factory=MAEConfig)

    PARAMS: ClassVar[tuple[str, ...]] = ("encoder",)

    def __post_init__(self) -> None:
        check_bf16(self.bf16)
        if self.pool not in POOLS:
            raise ValueError(f"pool must be one of {', '.join(POOLS)}, got {self.pool!r}")
        if self.init not in INITS:
            raise ValueError(f"init must be one of {', '.join(INITS)}, got {self.init!r}")
        if self.arch not in VIT_SIZES:
            raise ValueError(f"arch must be one of {', '.join(sorted(VIT_SIZES))}, got {self.arch!r}")
        if self.image_size % 16:
            raise ValueError(f"image_size must be a multiple of the patch size 16, got {self.image_size}")
        if self.init == "checkpoint":
            if not self.checkpoint:
                raise ValueError("init 'checkpoint' needs encoder.checkpoint (a file) and encoder.format")
            if self.format not in FORMATS:
                raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {self.format!r}")

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> EncoderConfig:
        return from_mapping(cls, params.get("encoder"), "encoder")


@dataclass(frozen=True)
class PretrainConfig:
    steps: int = 300
    batch_size: int = 32
    lr: float = 1e-3  # Adam
    image_size: int = 0  # 0: the base encoder's image size
    seed: int = 0
    bf16: bool | str = AUTO  # auto | true | false (hrp_pipeline.precision)
    head_hidden: int = 256
    augment: bool = True  # photometric jitter and blur (geometric ones would move the labels)
    loader_workers: int = 0  # processes reading the next batches' frames ahead (0: in the training process)
    checkpoint_every: int = 50
    log_every: int = 10
    lambdas: Lambdas = field(default_factory=Lambdas)
    finetune_scheme: str = "layernorm"

    #: lambda_* and finetune_scheme are top-level keys so that `dvc exp run -S lambda_hand=0` works.
    PARAMS: ClassVar[tuple[str, ...]] = ("pretrain", "lambda_ct", "lambda_hand", "lambda_obj", "finetune_scheme")

    def __post_init__(self) -> None:
        check_bf16(self.bf16)
        if self.finetune_scheme not in FINETUNE_SCHEMES:
            raise ValueError(f"finetune_scheme must be one of {', '.join(FINETUNE_SCHEMES)}, got {self.finetune_scheme!r}")
        if self.image_size and self.image_size % 16:
            raise ValueError(f"image_size must be a multiple of 16 (or 0), got {self.image_size}")
        for name in ("steps", "batch_size", "head_hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.loader_workers < 0:
            raise ValueError(f"loader_workers must be >= 0, got {self.loader_workers}")

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> PretrainConfig:
        section = dict(params.get("pretrain") or {})
        section["lambdas"] = {k: params[f"lambda_{k}"] for k in ("ct", "hand", "obj") if f"lambda_{k}" in params}
        if "finetune_scheme" in params:
            section["finetune_scheme"] = params["finetune_scheme"]
        return from_mapping(cls, section, "pretrain")
