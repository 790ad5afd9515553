"""Masked-autoencoder pre-training (He et al. 2022) of the project's ViT on the ingested frames.

The standard recipe at small scale: 75% of the patches are masked at random per image; the
encoder sees only the visible patches (plus the CLS token); a light decoder (its own width,
depth and learned position embeddings) reconstructs every patch from the encoded visible tokens
and mask tokens; the loss is the mean squared error on the *masked* patches of the per-patch
normalised pixels (``norm_pix_loss``). AdamW, linear warm-up then cosine decay.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from hrp_pipeline.encoders.attention import attention_kernels
from hrp_pipeline.encoders.vit import VisionTransformer


def patchify(images: torch.Tensor, patch: int) -> torch.Tensor:
    """(B, 3, H, W) -> (B, N, patch * patch * 3), patches in row-major order."""
    b, c, h, w = images.shape
    x = images.reshape(b, c, h // patch, patch, w // patch, patch)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(b, (h // patch) * (w // patch), patch * patch * c)


def random_masking(n: int, batch: int, mask_ratio: float, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices of the kept patches (B, n_keep) and the mask (B, N; 1 = masked), per image."""
    n_keep = max(1, int(round(n * (1 - mask_ratio))))
    noise = torch.rand(batch, n, generator=generator)
    order = noise.argsort(dim=1)
    keep = order[:, :n_keep]
    mask = torch.ones(batch, n)
    mask.scatter_(1, keep, 0.0)
    return keep, mask


class MAE(nn.Module):
    def __init__(self, encoder: VisionTransformer, decoder_dim: int = 128, decoder_depth: int = 2,
                 decoder_heads: int = 4, norm_pix_loss: bool = True) -> None:
        super().__init__()
        self.encoder = encoder
        self.norm_pix_loss = norm_pix_loss
        patch = encoder.patch_size
        self.decoder_embed = nn.Linear(encoder.embed_dim, decoder_dim)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, decoder_dim))
        self.decoder_pos_embed = nn.Parameter(torch.zeros(1, 1 + encoder.num_patches, decoder_dim))
        layer = nn.TransformerEncoderLayer(decoder_dim, decoder_heads, 4 * decoder_dim, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.decoder = nn.TransformerEncoder(layer, decoder_depth, enable_nested_tensor=False)
        self.decoder_norm = nn.LayerNorm(decoder_dim)
        self.decoder_pred = nn.Linear(decoder_dim, patch * patch * 3)
        nn.init.normal_(self.mask_token, std=0.02)
        nn.init.trunc_normal_(self.decoder_pos_embed, std=0.02)

    def forward(self, images: torch.Tensor, keep: torch.Tensor, mask: torch.Tensor,
                pixels: torch.Tensor) -> torch.Tensor:
        """The MAE loss of normalised ``images`` with the given masking; ``pixels`` are the targets in [0, 1]."""
        tokens = self.encoder.patch_tokens(images)  # (B, N, D) with position embeddings
        b, n, d = tokens.shape
        visible = torch.gather(tokens, 1, keep[..., None].expand(-1, -1, d))
        cls = self.encoder.cls_token_with_pos().expand(b, -1, -1)
        encoded = self.encoder.encode_tokens(torch.cat([cls, visible], dim=1))
        x = self.decoder_embed(encoded)
        full = self.mask_token.expand(b, n, -1).clone().to(x.dtype)
        full.scatter_(1, keep[..., None].expand(-1, -1, x.shape[-1]), x[:, 1:])
        x = torch.cat([x[:, :1], full], dim=1) + self.decoder_pos_embed.to(x.dtype)
        with attention_kernels(x):  # the decoder's attention, as the encoder's
            x = self.decoder(x)
        x = self.decoder_pred(self.decoder_norm(x))[:, 1:].float()
        target = patchify(pixels, self.encoder.patch_size).float()
        if self.norm_pix_loss:
            mean, var = target.mean(dim=-1, keepdim=True), target.var(dim=-1, keepdim=True)
            target = (target - mean) / (var + 1e-6).sqrt()
        per_patch = (x - target).pow(2).mean(dim=-1)
        return (per_patch * mask).sum() / mask.sum()


def warmup_cosine(step: int, steps: int, warmup: int, lr: float, min_lr: float = 0.0) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay to ``min_lr`` at ``steps``."""
    if step <= warmup:
        return lr * step / max(1, warmup)
    progress = (step - warmup) / max(1, steps - warmup)
    return min_lr + (lr - min_lr) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))
