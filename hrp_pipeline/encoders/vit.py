"""A plain-PyTorch Vision Transformer with timm's parameter names, so public checkpoints load.

:class:`VisionTransformer` (built by :func:`vit`) maps a normalised image batch to its CLS embedding;
:func:`resize_pos_embed` adapts the position table to another image size.
Design notes (why not timm, the parameter names, image size, normalisation, the pieces for MAE):
docs/design.md, section hrp_pipeline/encoders/vit.py.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from hrp_pipeline.encoders.attention import attention_kernels

__all__ = [
    "ACTIVATIONS", "IMAGENET_MEAN", "IMAGENET_STD", "POOLS", "VIT_SIZES", "VisionTransformer",
    "expected_layernorm_parameters", "layernorm_parameters", "resize_pos_embed", "vit",
]

#: ImageNet statistics (RGB), used by the timm / MAE / DINO / VC-1 / MVP / HRP weights.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

#: ``vit(size)`` configurations: the /16 models of the ViT and DeiT papers (heads = dim / 64).
VIT_SIZES: dict[str, dict[str, int]] = {
    "tiny": {"embed_dim": 192, "depth": 12, "num_heads": 3},
    "small": {"embed_dim": 384, "depth": 12, "num_heads": 6},
    "base": {"embed_dim": 768, "depth": 12, "num_heads": 12},
}

ACTIVATIONS = ("gelu", "quick_gelu")

#: How :meth:`VisionTransformer.forward` reads the final tokens into one embedding
#: (:attr:`VisionTransformer.pool`): ``cls``, the CLS token (width D, the paper's); ``mean``, the
#: mean patch token (D); ``grid2``, the patch tokens averaged over the 2 x 2 quadrants of the
#: patch grid, concatenated (4 D), which keeps roughly where things are (docs/experiments.md);
#: ``grid2kp``, ``grid2`` followed by each channel's spatial soft-argmax over the patch grid (its
#: expected x, then y, in [-1, 1] at the patch centres: 6 D), where a channel's strongest patches are.
POOLS = ("cls", "mean", "grid2", "grid2kp")
_POOL_WIDTH = {"cls": 1, "mean": 1, "grid2": 4, "grid2kp": 6}  # out_dim / embed_dim


def spatial_soft_argmax(maps: torch.Tensor) -> torch.Tensor:
    """``(B, D, H, W)`` -> ``(B, 2 D)``: per channel, the mean position under a softmax over the
    H x W cells (x of every channel, then y), cell centres spanning [-1, 1]; a single cell: 0."""
    b, d, h, w = maps.shape
    weights = torch.softmax(maps.flatten(2).float(), dim=-1).reshape(b, d, h, w)
    xs = torch.linspace(-1, 1, w) if w > 1 else torch.zeros(1)
    ys = torch.linspace(-1, 1, h) if h > 1 else torch.zeros(1)
    x = (weights.sum(2) * xs.to(weights.device)).sum(-1)
    y = (weights.sum(3) * ys.to(weights.device)).sum(-1)
    return torch.cat([x, y], dim=1).to(maps.dtype)


class QuickGELU(nn.Module):
    """``x * sigmoid(1.702 x)``: the GELU approximation OpenAI's CLIP was trained with."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(1.702 * x)



class PatchEmbed(nn.Module):
    """Non-overlapping ``patch_size`` patches -> ``(B, N, D)``, patches in row-major order."""

    def __init__(self, patch_size: int, embed_dim: int, bias: bool) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, embed_dim, kernel_size=patch_size, stride=patch_size, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class Attention(nn.Module):
    """Multi-head self-attention with one fused ``qkv`` projection (timm's layout).

    ``qkv.weight`` is ``(3D, D)``: rows ``[0, D)`` give the queries, ``[D, 2D)`` the keys,
    ``[2D, 3D)`` the values, and within each, head ``h`` owns rows ``[h*hd, (h+1)*hd)``. This
    is also the row order of ``nn.MultiheadAttention``'s ``in_proj_weight`` (CLIP).
    """

    def __init__(self, dim: int, num_heads: int, qkv_bias: bool) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, length, dim = x.shape
        qkv = self.qkv(x).reshape(batch, length, 3, self.num_heads, dim // self.num_heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, heads, L, head_dim)
        with attention_kernels(q):
            out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(batch, length, dim))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int, act: str) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU() if act == "gelu" else QuickGELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    """Pre-LN transformer block: ``x + attn(norm1(x))``, then ``x + mlp(norm2(x))``."""

    def __init__(self, dim: int, num_heads: int, mlp_hidden: int, qkv_bias: bool, act: str, eps: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        self.attn = Attention(dim, num_heads, qkv_bias)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, mlp_hidden, act)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


def _grid_of(size: int | Sequence[int]) -> tuple[int, int]:
    if isinstance(size, int):
        return (size, size)
    rows, cols = size
    return (int(rows), int(cols))


def resize_pos_embed(
    pos_embed: torch.Tensor,
    new_grid: int | Sequence[int],
    old_grid: int | Sequence[int] | None = None,
) -> torch.Tensor:
    """Interpolate a ``(1, 1 + N, D)`` position table to ``new_grid`` patches; CLS entry kept.

    The ``N`` patch entries are read as an ``old_grid`` (rows, cols) grid in row-major order
    (square ``sqrt(N)`` when not given), resized with bicubic interpolation
    (``align_corners=False``, ``antialias=True`` as timm's ``resample_abs_pos_embed``; the
    antialias filter only acts when shrinking) and flattened back. Computed in float32 for
    half-precision tables, returned in the input's dtype. Returns ``pos_embed`` itself when
    the grids already agree.
    """
    if pos_embed.ndim != 3 or pos_embed.shape[0] != 1 or pos_embed.shape[1] < 2:
        raise ValueError(f"pos_embed must be (1, 1 + N, D), got {tuple(pos_embed.shape)}")
    n_patches = pos_embed.shape[1] - 1
    if old_grid is None:
        side = math.isqrt(n_patches)
        if side * side != n_patches:
            raise ValueError(f"pos_embed has {n_patches} patch entries, not a square grid: pass old_grid")
        old = (side, side)
    else:
        old = _grid_of(old_grid)
        if old[0] * old[1] != n_patches:
            raise ValueError(f"old_grid {old} does not hold the table's {n_patches} patch entries")
    new = _grid_of(new_grid)
    if min(new) < 1:
        raise ValueError(f"new_grid must be positive, got {new}")
    if new == old:
        return pos_embed
    dim = pos_embed.shape[2]
    cls, patches = pos_embed[:, :1], pos_embed[:, 1:]
    work_dtype = torch.float32 if pos_embed.dtype in (torch.float16, torch.bfloat16) else pos_embed.dtype
    grid = patches.to(work_dtype).reshape(1, old[0], old[1], dim).permute(0, 3, 1, 2)
    grid = F.interpolate(grid, size=new, mode="bicubic", align_corners=False, antialias=True)
    patches = grid.permute(0, 2, 3, 1).reshape(1, new[0] * new[1], dim).to(pos_embed.dtype)
    return torch.cat([cls, patches], dim=1)


class VisionTransformer(nn.Module):
    """ViT encoder with timm's parameter names; ``forward(x) -> (B, D)`` CLS after the final norm.

    Args:
        embed_dim, depth, num_heads: width ``D``, number of blocks, attention heads.
        patch_size: side of the square patches (the stride of ``patch_embed.proj``).
        image_size: the square size whose grid ``pos_embed`` holds; other sizes (multiples of
            ``patch_size``) run with an interpolated table.
        mlp_ratio: hidden width of the MLP, as a multiple of ``D``.
        qkv_bias: whether ``attn.qkv`` has a bias (timm ViTs and CLIP do).
        patch_bias: whether ``patch_embed.proj`` has a bias (CLIP's ``conv1`` has none).
        pre_norm: add ``norm_pre``, a LayerNorm after the position embeddings (CLIP's ln_pre).
        act: ``"gelu"`` (exact, erf) or ``"quick_gelu"`` (OpenAI CLIP).
        eps: LayerNorm epsilon (1e-6 for timm-family weights, 1e-5 for CLIP).
        mean, std: RGB statistics the weights expect inputs to be normalised with.
    """

    def __init__(
        self,
        embed_dim: int,
        depth: int,
        num_heads: int,
        patch_size: int = 16,
        image_size: int = 224,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        pre_norm: bool = False,
        act: str = "gelu",
        eps: float = 1e-6,
        patch_bias: bool = True,
        mean: Sequence[float] = IMAGENET_MEAN,
        std: Sequence[float] = IMAGENET_STD,
    ) -> None:
        super().__init__()
        for name, value in (("embed_dim", embed_dim), ("depth", depth), ("num_heads", num_heads),
                            ("patch_size", patch_size), ("image_size", image_size)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if embed_dim % num_heads:
            raise ValueError(f"embed_dim {embed_dim} is not divisible by num_heads {num_heads}")
        if image_size % patch_size:
            raise ValueError(f"image_size {image_size} is not a multiple of patch_size {patch_size}")
        if act not in ACTIVATIONS:
            raise ValueError(f"act must be one of {ACTIVATIONS}, got {act!r}")
        mlp_hidden = round(embed_dim * mlp_ratio)  # round, not int(): 768 * (3072 / 768) may be 3071.999...
        if mlp_hidden < 1:
            raise ValueError(f"mlp_ratio {mlp_ratio} gives an empty MLP")
        self.embed_dim = embed_dim
        self.depth = depth
        self.num_heads = num_heads
        self.patch_size = patch_size
        self.image_size = image_size
        self.mlp_ratio = float(mlp_ratio)
        self.qkv_bias = bool(qkv_bias)
        self.patch_bias = bool(patch_bias)
        self.pre_norm = bool(pre_norm)
        self.act = act
        self.eps = float(eps)
        self.grid_size = (image_size // patch_size, image_size // patch_size)
        self.num_patches = self.grid_size[0] * self.grid_size[1]

        self.patch_embed = PatchEmbed(patch_size, embed_dim, bias=patch_bias)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + self.num_patches, embed_dim))
        if pre_norm:
            self.norm_pre = nn.LayerNorm(embed_dim, eps=eps)
        self.blocks = nn.ModuleList(
            Block(embed_dim, num_heads, mlp_hidden, qkv_bias, act, eps) for _ in range(depth)
        )
        self.norm = nn.LayerNorm(embed_dim, eps=eps)
        self.register_buffer("mean", torch.empty(3), persistent=False)
        self.register_buffer("std", torch.empty(3), persistent=False)
        self.set_normalisation(mean, std)
        self._pos_cache: tuple[tuple, torch.Tensor] | None = None
        self.init_weights()

    # -- construction helpers --------------------------------------------------------------
    @property
    def arch(self) -> dict:
        """The constructor arguments that fix the architecture (the native format's ``arch``)."""
        return {
            "embed_dim": self.embed_dim, "depth": self.depth, "num_heads": self.num_heads,
            "patch_size": self.patch_size, "image_size": self.image_size, "mlp_ratio": self.mlp_ratio,
            "qkv_bias": self.qkv_bias, "patch_bias": self.patch_bias, "pre_norm": self.pre_norm,
            "act": self.act, "eps": self.eps,
        }

    @property
    def num_layernorms(self) -> int:
        """LayerNorm modules: 2 per block, the final ``norm``, plus ``norm_pre`` if present."""
        return 2 * self.depth + 1 + int(self.pre_norm)

    @property
    def normalisation(self) -> dict[str, list[float]]:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    def set_normalisation(self, mean: Sequence[float], std: Sequence[float]) -> None:
        """Set the RGB mean/std the weights expect (kept on the module's device, float32)."""
        # An explicit CPU device: a ``with torch.device("meta")`` block must not swallow them.
        mean_t = torch.as_tensor(mean, dtype=torch.float32, device="cpu").reshape(-1)
        std_t = torch.as_tensor(std, dtype=torch.float32, device="cpu").reshape(-1)
        if mean_t.numel() != 3 or std_t.numel() != 3 or not bool((std_t > 0).all()):
            raise ValueError(f"mean and std must be 3 numbers each, std > 0; got {mean}, {std}")
        device = self.cls_token.device if hasattr(self, "cls_token") else None
        if device is not None and device.type == "meta":
            device = None  # normalisation is metadata: keep it real even on a meta-device model
        self.mean = mean_t.to(device)
        self.std = std_t.to(device)

    def init_weights(self) -> None:
        """timm's default initialisation: truncated normal (std 0.02) for ``pos_embed`` and the
        linear weights, zero biases, ``cls_token`` ~ N(0, 1e-6), LayerNorms at identity. Nothing on
        the meta device, where a checkpoint's weights replace them: drawing there takes no random
        numbers, but torch's meta path for ``normal_`` imports ``torch._dynamo`` (3 s of every load)."""
        if self.cls_token.is_meta:
            return
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.trunc_normal_(module.weight, std=0.02)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, nn.LayerNorm):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    # -- forward pass, in pieces -----------------------------------------------------------
    def normalise(self, batch01: torch.Tensor) -> torch.Tensor:
        """``(batch01 - mean) / std`` per channel, for a ``(B, 3, H, W)`` batch in ``[0, 1]``."""
        mean = self.mean.to(batch01.device, batch01.dtype).view(1, 3, 1, 1)
        std = self.std.to(batch01.device, batch01.dtype).view(1, 3, 1, 1)
        return (batch01 - mean) / std

    def input_grid(self, height: int, width: int) -> tuple[int, int]:
        if height % self.patch_size or width % self.patch_size:
            raise ValueError(
                f"input size {height}x{width} is not a multiple of the patch size {self.patch_size}"
            )
        return (height // self.patch_size, width // self.patch_size)

    def pos_embed_for(self, grid: tuple[int, int]) -> torch.Tensor:
        """The ``(1, 1 + rows * cols, D)`` position table for an input ``grid`` of patches.

        ``pos_embed`` itself at the model's own grid; otherwise the interpolated table, cached
        (keyed on the grid and the parameter's storage and version counter, so an optimiser
        step or ``load_state_dict`` invalidates it) unless a gradient must flow through it.
        """
        grid = _grid_of(grid)
        table = self.pos_embed
        if grid == self.grid_size:
            return table
        if torch.is_grad_enabled() and table.requires_grad:
            return resize_pos_embed(table, grid, self.grid_size)
        key = (grid, table.data_ptr(), table._version, table.dtype, table.device,
               torch.is_inference_mode_enabled())
        if self._pos_cache is None or self._pos_cache[0] != key:
            with torch.no_grad():
                self._pos_cache = (key, resize_pos_embed(table, grid, self.grid_size))
        return self._pos_cache[1]

    def patch_tokens(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` -> ``(B, N, D)``: patch embeddings plus their position embeddings."""
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"expected a (B, 3, H, W) batch, got {tuple(x.shape)}")
        grid = self.input_grid(x.shape[2], x.shape[3])
        return self.patch_embed(x) + self.pos_embed_for(grid)[:, 1:]

    def cls_token_with_pos(self) -> torch.Tensor:
        """``(1, 1, D)``: the CLS token plus its position embedding."""
        return self.cls_token + self.pos_embed[:, :1]

    def encode_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
        """``(B, L, D)`` embedded tokens -> ``(B, L, D)``: ``norm_pre`` (if any), blocks, ``norm``."""
        x = self.norm_pre(tokens) if self.pre_norm else tokens
        for block in self.blocks:
            x = block(x)
        return self.norm(x)

    @property
    def pool(self) -> str:
        """How the final tokens become the embedding (:data:`POOLS`; not a weight: the native
        format stores it beside the architecture). Default ``cls``."""
        return getattr(self, "_pool", "cls")

    @pool.setter
    def pool(self, value: str) -> None:
        if value not in POOLS:
            raise ValueError(f"pool must be one of {', '.join(POOLS)}, got {value!r}")
        self._pool = value

    @property
    def out_dim(self) -> int:
        """Width of :meth:`forward`'s embedding: ``embed_dim``, 4 x it for ``grid2``, 6 x for ``grid2kp``."""
        return self.embed_dim * _POOL_WIDTH[self.pool]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised ``(B, 3, H, W)`` -> ``(B, out_dim)``: the final tokens (after the final norm)
        read by :attr:`pool` (the CLS token by default)."""
        patches = self.patch_tokens(x)
        cls = self.cls_token_with_pos().expand(patches.shape[0], -1, -1).to(patches.dtype)
        tokens = self.encode_tokens(torch.cat([cls, patches], dim=1))
        if self.pool == "cls":
            return tokens[:, 0]
        patch_out = tokens[:, 1:]
        if self.pool == "mean":
            return patch_out.mean(dim=1)
        b, _, d = patch_out.shape
        grid = self.input_grid(x.shape[2], x.shape[3])
        maps = patch_out.transpose(1, 2).reshape(b, d, *grid)
        quadrants = F.adaptive_avg_pool2d(maps, 2).flatten(1)  # (B, D * 4): channels of quadrant 0..3
        if self.pool == "grid2":
            return quadrants
        return torch.cat([quadrants, spatial_soft_argmax(maps)], dim=1)  # grid2kp: (B, D * 6)

    def extra_repr(self) -> str:
        return f"image_size={self.image_size}, patch_size={self.patch_size}, grid={self.grid_size}"


def vit(size: str, image_size: int = 224, **overrides) -> VisionTransformer:
    """ViT-Ti/16, ViT-S/16 or ViT-B/16 (``size`` = tiny | small | base) at ``image_size``.

    ``overrides`` go to :class:`VisionTransformer` (``patch_size``, ``depth``, ``pre_norm``, ...).
    """
    if size not in VIT_SIZES:
        raise ValueError(f"unknown ViT size {size!r}; choose one of {sorted(VIT_SIZES)}")
    return VisionTransformer(**{**VIT_SIZES[size], "image_size": image_size, **overrides})


def layernorm_parameters(model: nn.Module) -> list[nn.Parameter]:
    """The affine parameters (gamma, beta) of every ``nn.LayerNorm`` in ``model``, by module type.

    For a :class:`VisionTransformer` the count is
    :func:`expected_layernorm_parameters` ``(depth, pre_norm)`` =
    ``2 * (2 * depth + 1 + pre_norm)`` (two per block, the final ``norm``, ``norm_pre`` if
    present; gamma and beta each): 50 for ViT-Ti/S/B, 52 with CLIP's ``norm_pre``. Callers that
    train only these should assert that count, e.g.
    ``assert len(params) == 2 * model.num_layernorms``.
    """
    found: list[nn.Parameter] = []
    seen: set[int] = set()
    for module in model.modules():
        if isinstance(module, nn.LayerNorm):
            for param in (module.weight, module.bias):
                if param is not None and id(param) not in seen:
                    seen.add(id(param))
                    found.append(param)
    return found


def expected_layernorm_parameters(depth: int, pre_norm: bool = False) -> int:
    """How many tensors :func:`layernorm_parameters` returns for a ViT of ``depth`` blocks."""
    return 2 * (2 * depth + 1 + int(pre_norm))
