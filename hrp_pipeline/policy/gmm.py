"""A Gaussian-mixture action head (robomimic's GMM actor convention, docs/reference.md section 6).

From a feature vector ``(B, F)`` three linear heads give, for ``K`` modes and ``A`` action
dimensions::

    means  (B, K, A)  = tanh(mean(features))          (the tanh only with tanh_means=True)
    stds   (B, K, A)  = softplus(scale(features)) + min_std
    logits (B, K)     = logits(features)

and the action distribution is ``MixtureSameFamily(Categorical(logits),
Independent(Normal(means, stds), 1))``: a diagonal Gaussian per mode, mixed by
``softmax(logits)``. Its log-density is
``log sum_k softmax(logits)_k prod_a N(a_a; mu_ka, sigma_ka)``.

Evaluation ("low noise", robomimic's ``low_noise_eval``): the predicted stds are replaced by
``min_std`` (1e-4), so a sample is, to within about ``min_std``, the mean of one mode; the mode
is drawn from the mixing distribution (``mode="sample"``, the robomimic default) or is the one
with the largest mixing weight (``mode="most_likely"``).

The head runs in float32 even inside a bf16 autocast region: with stds down to 1e-4 the
log-likelihood needs more than bf16's 8 bits of mantissa.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import distributions as D
from torch import nn

__all__ = ["SAMPLE_MODES", "GMMHead", "GMMParams"]

#: How :meth:`GMMHead.sample` picks the mode: draw it from the mixing distribution, or argmax.
SAMPLE_MODES = ("sample", "most_likely")


class GMMParams(NamedTuple):
    means: torch.Tensor  # (B, K, A)
    stds: torch.Tensor  # (B, K, A), > 0
    logits: torch.Tensor  # (B, K), unnormalised mixing log-weights


class GMMHead(nn.Module):
    """Linear heads for a ``modes``-component diagonal Gaussian mixture over ``action_dim``.

    Parameters: ``mean`` (``in_dim -> modes * action_dim``), ``scale`` (same shapes) and
    ``logits`` (``in_dim -> modes``), all ``nn.Linear``; row ``k * action_dim + a`` of the
    ``mean`` and ``scale`` weights belongs to mode ``k``, action dimension ``a``.
    """

    def __init__(self, in_dim: int, action_dim: int, modes: int = 5, min_std: float = 1e-4,
                 tanh_means: bool = True) -> None:
        super().__init__()
        for name, value in (("in_dim", in_dim), ("action_dim", action_dim), ("modes", modes)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not min_std > 0:
            raise ValueError(f"min_std must be > 0, got {min_std}")
        self.in_dim = in_dim
        self.action_dim = action_dim
        self.modes = modes
        self.min_std = float(min_std)
        self.tanh_means = bool(tanh_means)
        self.mean = nn.Linear(in_dim, modes * action_dim)
        self.scale = nn.Linear(in_dim, modes * action_dim)
        self.logits = nn.Linear(in_dim, modes)

    def params(self, features: torch.Tensor, low_noise: bool = False) -> GMMParams:
        """Means, stds and mixing logits for ``(B, in_dim)`` features (float32).

        ``low_noise=True`` sets every std to ``min_std`` (the evaluation setting).
        """
        if features.ndim != 2 or features.shape[1] != self.in_dim:
            raise ValueError(f"expected features of shape (B, {self.in_dim}), got {tuple(features.shape)}")
        batch = features.shape[0]
        with torch.autocast(device_type=features.device.type, enabled=False):
            features = features.float()
            means = self.mean(features).view(batch, self.modes, self.action_dim)
            if self.tanh_means:
                means = torch.tanh(means)
            if low_noise:
                stds = torch.full_like(means, self.min_std)
            else:
                stds = F.softplus(self.scale(features)).view(batch, self.modes, self.action_dim) + self.min_std
            logits = self.logits(features)
        return GMMParams(means, stds, logits)

    def distribution(self, features: torch.Tensor, low_noise: bool = False) -> D.MixtureSameFamily:
        """The action distribution: batch shape ``(B,)``, event shape ``(action_dim,)``."""
        means, stds, logits = self.params(features, low_noise)
        components = D.Independent(D.Normal(means, stds), 1)
        return D.MixtureSameFamily(D.Categorical(logits=logits), components)

    def log_prob(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``(B,)`` log-densities of ``(B, action_dim)`` actions under the predicted mixture."""
        if actions.ndim != 2 or actions.shape[1] != self.action_dim:
            raise ValueError(f"expected actions of shape (B, {self.action_dim}), got {tuple(actions.shape)}")
        # The log-density of :meth:`distribution`, written out: the same sum, without the
        # distribution objects (a third of a training step's forward pass on the CPU).
        means, stds, logits = self.params(features)
        z = (actions.float().unsqueeze(1) - means) / stds
        per_mode = (-0.5 * z.square() - stds.log()).sum(-1) - 0.5 * math.log(2 * math.pi) * self.action_dim
        return torch.logsumexp(per_mode + torch.log_softmax(logits, dim=1), dim=1)

    def sample(self, features: torch.Tensor, low_noise: bool = True, generator: torch.Generator | None = None,
               mode: str = "sample") -> torch.Tensor:
        """``(B, action_dim)`` actions: pick a mode per row, then ``mean + std * N(0, 1)``.

        ``mode="sample"`` draws the mode from ``softmax(logits)``; ``"most_likely"`` takes its
        argmax. With ``low_noise`` (the default, for evaluation) the std is ``min_std``. The
        draws come from ``generator`` (on the generator's device) when given, so the same
        generator state gives the same actions.
        """
        return self.draw(self.params(features, low_noise), generator, mode)

    @staticmethod
    def draw(params: GMMParams, generator: torch.Generator | None = None, mode: str = "sample") -> torch.Tensor:
        """The draws of :meth:`sample` from already computed ``params`` (``(B, action_dim)``)."""
        if mode not in SAMPLE_MODES:
            raise ValueError(f"mode must be one of {SAMPLE_MODES}, got {mode!r}")
        means, stds, logits = params
        draw_device = generator.device if generator is not None else means.device
        if mode == "most_likely":
            index = logits.argmax(dim=1)
        else:
            probs = torch.softmax(logits, dim=1).to(draw_device)
            index = torch.multinomial(probs, 1, generator=generator).squeeze(1).to(means.device)
        rows = torch.arange(means.shape[0], device=means.device)
        noise = torch.randn(means.shape[0], means.shape[2], generator=generator, device=draw_device)
        return means[rows, index] + stds[rows, index] * noise.to(means.device)

    def extra_repr(self) -> str:
        return (f"in_dim={self.in_dim}, action_dim={self.action_dim}, modes={self.modes}, "
                f"min_std={self.min_std}, tanh_means={self.tanh_means}")
