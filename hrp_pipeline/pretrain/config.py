"""Typed params of the ``base_encoder`` and ``pretrain`` stages."""

from __future__ import annotations

from dataclasses import field
from typing import Annotated, ClassVar

from hrp_pipeline.config import (FINETUNE_SCHEMES, POSITIVE, TRUE_FALSE_AUTO, ConfigError, Params, at_least, from_mapping,
                                 one_of, section, within)
from hrp_pipeline.encoders.checkpoints import FORMATS
from hrp_pipeline.encoders.vit import POOLS, VIT_SIZES
from hrp_pipeline.precision import AUTO
from hrp_pipeline.pretrain.hrp import Lambdas

INITS = ("mae", "random", "checkpoint")


@section
class MAEConfig:
    steps: Annotated[int, at_least(1)] = 300
    batch_size: Annotated[int, at_least(1)] = 32
    lr: Annotated[float, POSITIVE] = 5e-4  # peak AdamW learning rate (absolute, not scaled by the batch size)
    warmup_steps: Annotated[int, at_least(0)] = 20
    weight_decay: Annotated[float, at_least(0)] = 0.05
    mask_ratio: Annotated[float, within(0, 1, high_open=True)] = 0.75
    decoder_dim: Annotated[int, at_least(1)] = 128
    decoder_depth: Annotated[int, at_least(1)] = 2
    decoder_heads: Annotated[int, at_least(1)] = 4
    norm_pix_loss: bool = True
    min_crop_scale: Annotated[float, within(0, 1)] = 0.5  # random resized crop scale range [min, 1], plus horizontal flips
    checkpoint_every: Annotated[int, at_least(1)] = 50
    log_every: Annotated[int, at_least(1)] = 10

    def __post_init__(self) -> None:
        if self.decoder_dim % self.decoder_heads:
            raise ValueError(f"decoder_heads ({self.decoder_heads}) must divide decoder_dim ({self.decoder_dim})")



@section
class EncoderConfig:
    init: Annotated[str, one_of(INITS)] = "mae"  # mae | random | checkpoint
    arch: Annotated[str, one_of(sorted(VIT_SIZES))] = "tiny"  # tiny | small | base (ViT-*/16), for mae and random
    image_size: Annotated[int, at_least(16)] = 112
    checkpoint: str = ""  # for init: checkpoint, a public checkpoint file
    format: str = ""  # its layout: mae | vc1 | mvp | dino | hrp | clip | timm | hf | native
    seed: Annotated[int, at_least(0)] = 0
    bf16: Annotated[bool | str, TRUE_FALSE_AUTO] = AUTO  # auto | true | false (hrp_pipeline.precision)
    pool: Annotated[str, one_of(POOLS)] = "grid2kp"  # the embedding from the final tokens: cls | mean | grid2 | grid2kp
    mae: MAEConfig = field(default_factory=MAEConfig)

    PARAMS: ClassVar[tuple[str, ...]] = ("encoder",)

    def __post_init__(self) -> None:
        if self.image_size % 16:
            raise ValueError(f"image_size must be a multiple of the patch size 16, got {self.image_size}")
        if self.init == "checkpoint":
            if not self.checkpoint:
                raise ValueError("init 'checkpoint' needs encoder.checkpoint (a file) and encoder.format")
            if self.format not in FORMATS:
                raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {self.format!r}")

    @classmethod
    def from_params(cls, params: Params) -> EncoderConfig:
        return from_mapping(cls, params.part("encoder"), "encoder")


@section
class PretrainConfig:
    steps: Annotated[int, at_least(1)] = 300
    batch_size: Annotated[int, at_least(1)] = 32
    lr: Annotated[float, POSITIVE] = 1e-3  # Adam
    image_size: Annotated[int, at_least(0)] = 0  # 0: the base encoder's image size
    seed: Annotated[int, at_least(0)] = 0
    bf16: Annotated[bool | str, TRUE_FALSE_AUTO] = AUTO  # auto | true | false (hrp_pipeline.precision)
    head_hidden: Annotated[int, at_least(1)] = 256
    augment: bool = True  # photometric jitter and blur (geometric ones would move the labels)
    loader_workers: Annotated[int, at_least(0)] = 0  # processes reading the next batches' frames ahead (0: in the training process)
    checkpoint_every: Annotated[int, at_least(1)] = 50
    log_every: Annotated[int, at_least(1)] = 10
    lambdas: Lambdas = field(default_factory=Lambdas)
    finetune_scheme: Annotated[str, one_of(FINETUNE_SCHEMES)] = "layernorm"

    #: lambda_* and finetune_scheme are top-level keys so that `dvc exp run -S lambda_hand=0` works.
    PARAMS: ClassVar[tuple[str, ...]] = ("pretrain", "lambda_ct", "lambda_hand", "lambda_obj", "finetune_scheme")

    def __post_init__(self) -> None:
        if self.image_size and self.image_size % 16:
            raise ValueError(f"image_size must be a multiple of 16 (or 0), got {self.image_size}")

    @classmethod
    def from_params(cls, params: Params) -> PretrainConfig:
        values = params.part("pretrain", "finetune_scheme")
        if "lambdas" in values:
            raise ConfigError("pretrain.lambdas: the loss weights are the top-level keys lambda_ct, lambda_hand, "
                              "lambda_obj (more than one stage reads them); set them there")
        values["lambdas"] = {k: getattr(params.top, f"lambda_{k}") for k in ("ct", "hand", "obj")}
        return from_mapping(cls, values, "pretrain")
