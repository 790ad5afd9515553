"""The policy head's optional projection of an image embedding onto its principal components
(``policy.embed_components``; docs/design.md, section "hrp_pipeline/policy/policy.py").

    >>> x = torch.tensor([[0.0, 0.0], [1.0, 2.0], [2.0, 4.0]])
    >>> mean, std, basis = principal_directions(x, 1)
    >>> basis.T
    tensor([[0.7071, 0.7071]], dtype=torch.float64)
"""

from __future__ import annotations

import torch

__all__ = ["principal_directions"]

_TINY = 1e-8  # a column whose spread is below this is constant: it standardises with spread 1


def principal_directions(x: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(mean, std, basis)`` of the rows ``x`` ``(N, D)``: each column's mean and spread
    (population std; 1 for a constant column), and the first ``k`` principal directions of the
    standardised rows as the columns of ``basis`` ``(D, k)``, strongest first (zero columns where
    the rows span fewer). Deterministic: the SVD, each direction's sign fixed so that its largest
    entry is positive. In float64; ``x`` needs at least 2 rows."""
    x = x.double()
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError(f"fitting {k} components needs at least 2 embeddings (N, D), got {tuple(x.shape)}")
    mean = x.mean(dim=0)
    std = x.std(dim=0, unbiased=False)
    std = torch.where(std < _TINY, torch.ones_like(std), std)
    _, _, vh = torch.linalg.svd((x - mean) / std, full_matrices=False)
    found = vh[:k].T  # (D, min(k, N, D))
    signs = torch.sign(found.gather(0, found.abs().argmax(dim=0, keepdim=True)))
    basis = torch.zeros(x.shape[1], k, dtype=torch.float64)
    basis[:, : found.shape[1]] = found * torch.where(signs == 0, 1.0, signs)
    return mean, std, basis
