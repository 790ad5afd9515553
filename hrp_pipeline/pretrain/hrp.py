"""HRP: three affordance heads on the embedding, the masked loss, and which weights train."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from hrp_pipeline.config import FINETUNE_SCHEMES, PAPER_LAMBDAS
from hrp_pipeline.encoders.vit import expected_layernorm_parameters, layernorm_parameters


@dataclass(frozen=True)
class Lambdas:
    """Loss weights (params lambda_ct, lambda_hand, lambda_obj; defaults: the paper's, config.PAPER_LAMBDAS)."""

    ct: float = PAPER_LAMBDAS["lambda_ct"]
    hand: float = PAPER_LAMBDAS["lambda_hand"]
    obj: float = PAPER_LAMBDAS["lambda_obj"]

    def __post_init__(self) -> None:
        for name in ("ct", "hand", "obj"):
            if getattr(self, name) < 0:
                raise ValueError(f"lambda_{name} must be >= 0, got {getattr(self, name)}")


def _mlp(dim: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, out))


class AffordanceHeads(nn.Module):
    """p_c (2 x contact_modes), p_h (2), p_b (4): small MLPs on the (B, D) embedding."""

    def __init__(self, dim: int, contact_modes: int = 5, hidden: int = 256) -> None:
        super().__init__()
        self.contact = _mlp(dim, hidden, 2 * contact_modes)
        self.hand = _mlp(dim, hidden, 2)
        self.object = _mlp(dim, hidden, 4)

    def forward(self, embedding: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"contact": self.contact(embedding), "hand": self.hand(embedding), "object": self.object(embedding)}


class HRPModel(nn.Module):
    """Encoder + heads; ``forward(batch)`` takes the already-normalised ``image``."""

    def __init__(self, encoder: nn.Module, heads: AffordanceHeads) -> None:
        super().__init__()
        self.encoder = encoder
        self.heads = heads

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.heads(self.encoder(image))


def _l2(diff: torch.Tensor) -> torch.Tensor:
    # ||x||_2 per row; the epsilon keeps the gradient finite at exactly zero.
    return torch.sqrt(diff.float().pow(2).sum(dim=-1) + 1e-12)


def hrp_loss(pred: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], lambdas: Lambdas
             ) -> tuple[torch.Tensor, dict[str, float]]:
    """L = mean over the batch of m_c·λ_ct·||c - p_c|| + m_h·λ_hand·||h - p_h|| + m_b·λ_obj·||b - p_b||.

    Also returns each unweighted term averaged over the rows that have that label (for logging).
    """
    terms = {}
    total = torch.zeros((), device=batch["hand"].device)
    for name, key, weight in (("contact", "contact", lambdas.ct), ("hand", "hand", lambdas.hand),
                              ("object", "object", lambdas.obj)):
        mask = batch[f"{key}_mask"].float()
        distance = _l2(batch[key] - pred[key])
        total = total + (weight * mask * distance).mean()
        with torch.no_grad():
            terms[f"{name}_l2"] = float((distance * mask).sum() / mask.sum().clamp(min=1))
    return total, terms


def select_trainable(model: HRPModel, scheme: str) -> list[nn.Parameter]:
    """Freeze what the scheme keeps fixed; returns the encoder parameters that train.

    ``layernorm``: only the encoder's LayerNorm gamma and beta (selected by module type; their
    count is asserted against the architecture), plus the heads. ``all``: every weight.
    """
    if scheme not in FINETUNE_SCHEMES:
        raise ValueError(f"finetune_scheme must be one of {', '.join(FINETUNE_SCHEMES)}, got {scheme!r}")
    encoder = model.encoder
    if scheme == "all":
        for p in encoder.parameters():
            p.requires_grad_(True)
        return list(encoder.parameters())
    norms = layernorm_parameters(encoder)
    expected = expected_layernorm_parameters(encoder.depth, encoder.pre_norm)
    assert len(norms) == expected, f"found {len(norms)} LayerNorm tensors, expected {expected}"
    for p in encoder.parameters():
        p.requires_grad_(False)
    for p in norms:
        p.requires_grad_(True)
    return norms
