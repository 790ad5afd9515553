"""ViT encoders: a plain-PyTorch ViT with timm's names, and loaders for the paper's checkpoints.

    from hrp_pipeline.encoders import load_encoder
    model = load_encoder("mae_pretrain_vit_base.pth", "mae")       # -> VisionTransformer
    embedding = model(model.normalise(batch01))                    # (B, 3, 224, 224) -> (B, 768)

Formats: mae, vc1, mvp, dino, hrp, timm, clip, hf, native (see :mod:`.checkpoints`).
"""

from hrp_pipeline.encoders.checkpoints import (
    CLIP_MEAN,
    CLIP_STD,
    FORMATS,
    CheckpointError,
    LoadReport,
    load_encoder,
    read_checkpoint,
    read_native_metadata,
    save_native,
)
from hrp_pipeline.checkpoint_files import TorchScriptState, read_torchscript
from hrp_pipeline.encoders.vit import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    VIT_SIZES,
    VisionTransformer,
    expected_layernorm_parameters,
    layernorm_parameters,
    resize_pos_embed,
    vit,
)

__all__ = [
    "CLIP_MEAN", "CLIP_STD", "FORMATS", "IMAGENET_MEAN", "IMAGENET_STD", "VIT_SIZES",
    "CheckpointError", "LoadReport", "TorchScriptState", "VisionTransformer", "expected_layernorm_parameters",
    "layernorm_parameters", "load_encoder", "read_checkpoint", "read_native_metadata",
    "read_torchscript", "resize_pos_embed", "save_native", "vit",
]
