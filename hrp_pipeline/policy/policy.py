"""Behaviour cloning policy: (embedding [+ proprio]) -> BatchNorm -> MLP -> 5-mode GMM.

:class:`BCPolicy` (``loss(batch)``, ``act(obs)``, ``act_batch``, ``reset()``, ``fit_normaliser``), with a
frozen or fine-tuned encoder; :func:`bc_loss` is the ``loss_fn`` for :func:`hrp_pipeline.training.train_loop`
and :func:`augment_seeds` seeds a step's augmentation from the batch.
Design notes (batch keys, encoder modes, batch-invariant acting, normalisation, augmentation seeds):
docs/design.md, section hrp_pipeline/policy/policy.py.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import nn

from hrp_pipeline.encoders.vit import VisionTransformer
from hrp_pipeline.images import images_to_float, resize_square
from hrp_pipeline.policy.augment import AugmentConfig
from hrp_pipeline.policy.augment import augment as augment_images
from hrp_pipeline.policy.gmm import GMMHead, GMMParams
from hrp_pipeline.policy.projection import principal_directions

__all__ = [
    "ACTION", "ACTION_BOUNDS", "AUG_SEED", "EMBED_CHUNK", "EMBEDDING", "IMAGE", "PROPRIO", "BCPolicy",
    "augment_seeds", "bc_loss", "images_to_float",
]

EMBEDDING = "embedding"
IMAGE = "image"
PROPRIO = "proprio"
ACTION = "action"
AUG_SEED = "aug_seed"

#: The env's action box (MetaWorld): :meth:`BCPolicy.act` clips to it.
ACTION_BOUNDS = (-1.0, 1.0)

#: Frames per encoder call when acting or embedding demos (fixed: see docs/design.md).
EMBED_CHUNK = 8

_TINY = 1e-6  # a std or half-range below this is treated as a constant dimension


def augment_seeds(batch_size: int, generator: torch.Generator) -> torch.Tensor:
    """``(batch_size,)`` int64 seeds for a batch's ``aug_seed`` key, drawn from ``generator``."""
    return torch.randint(0, 2**62, (batch_size,), generator=generator, dtype=torch.int64)


def bc_loss(model: nn.Module, batch: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
    """``loss_fn`` for :func:`~hrp_pipeline.training.train_loop`: ``model(batch)`` (DDP-safe)."""
    return model(batch)


def _as_tensor(values, name: str, dim: int) -> torch.Tensor:
    tensor = torch.as_tensor(np.asarray(values, dtype=np.float64))
    if tensor.ndim != 2 or tensor.shape[1] != dim or tensor.shape[0] < 1:
        raise ValueError(f"{name} must be (N, {dim}) with N >= 1, got {tuple(tensor.shape)}")
    if not bool(torch.isfinite(tensor).all()):
        raise ValueError(f"{name} holds non-finite values")
    return tensor


class BCPolicy(nn.Module):
    """The paper's behaviour-cloning policy; see docs/design.md for modes and batch keys.

    Args:
        embed_dim: width of the embedding (the encoder's ``out_dim`` when one is given).
        proprio_dim: proprioception entries concatenated to the embedding (0: none).
        action_dim: action entries.
        hidden: MLP widths; each layer is Linear, ReLU, Dropout(``dropout``).
        modes: GMM modes.
        encoder: the image encoder (required for ``finetune_encoder`` and for acting on images).
        finetune_encoder: train the encoder end to end on image batches (else frozen).
        image_size: side the images are resized to for the encoder (default its ``image_size``).
        augment: ``True`` for the default :class:`AugmentConfig`, a config, or ``False``/``None``.
        min_std: the GMM's std floor, also its evaluation std.
        embed_bf16: a frozen encoder embeds through a bfloat16 copy of its weights
            (:meth:`embed_frozen`); ignored when fine-tuning.
        embed_dropout: in training, dropout on the embedding's columns after the input
            normalisation (never on proprio): a ridge-like penalty on what the head reads from
            the embedding (0: none, the paper's head).
        embed_components: read the embedding through its first ``embed_components`` principal
            components (of the standardised columns), fitted on the training embeddings
            (:meth:`fit_projection`) before the input normalisation: the head sees that many
            numbers of the image, not ``embed_dim`` (0: the whole embedding, the paper's head;
            frozen mode only).
    """

    def __init__(
        self,
        embed_dim: int,
        proprio_dim: int = 4,
        action_dim: int = 4,
        hidden: Sequence[int] = (512, 512),
        dropout: float = 0.2,
        modes: int = 5,
        encoder: VisionTransformer | None = None,
        finetune_encoder: bool = False,
        image_size: int | None = None,
        augment: bool | AugmentConfig | None = True,
        min_std: float = 1e-4,
        embed_bf16: bool = False,
        embed_dropout: float = 0.0,
        embed_components: int = 0,
    ) -> None:
        super().__init__()
        if not isinstance(embed_dim, int) or embed_dim < 0 or (embed_dim == 0 and encoder is not None):
            raise ValueError(f"embed_dim must be a positive int (0: no image, no encoder), got {embed_dim!r}")
        if embed_dim + proprio_dim < 1:
            raise ValueError("a policy needs an embedding or proprioception (embed_dim + proprio_dim >= 1)")
        if not isinstance(proprio_dim, int) or proprio_dim < 0:
            raise ValueError(f"proprio_dim must be an int >= 0, got {proprio_dim!r}")
        if not 0 <= dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        if not 0 <= embed_dropout < 1 or (embed_dropout and embed_dim == 0):
            raise ValueError(f"embed_dropout must be in [0, 1) and needs an embedding, got {embed_dropout}")
        if not isinstance(embed_components, int) or not 0 <= embed_components <= embed_dim \
                or (embed_components and finetune_encoder):
            raise ValueError(f"embed_components must be an int in [0, embed_dim={embed_dim}], with a frozen "
                             f"encoder, got {embed_components!r}")
        if any(int(h) < 1 for h in hidden):
            raise ValueError(f"hidden widths must be positive, got {tuple(hidden)}")
        if finetune_encoder and encoder is None:
            raise ValueError("finetune_encoder=True needs an encoder")
        if encoder is not None and encoder.out_dim != embed_dim:
            raise ValueError(f"encoder.out_dim {encoder.out_dim} (pool {encoder.pool!r}) != embed_dim {embed_dim}")
        self.embed_dim = embed_dim
        self.proprio_dim = proprio_dim
        self.embed_dropout = float(embed_dropout)
        self.embed_components = embed_components
        self.action_dim = action_dim
        self.finetune_encoder = bool(finetune_encoder)
        self.embed_bf16 = bool(embed_bf16) and not self.finetune_encoder
        self._bf16_copy: list[VisionTransformer] = []  # a list: not a submodule, not in state_dict
        if augment is True:
            augment = AugmentConfig()
        self.augment_config: AugmentConfig | None = augment or None
        self.image_size = image_size if image_size is not None else (encoder.image_size if encoder else None)

        self.encoder = encoder
        if encoder is not None and not self.finetune_encoder:
            encoder.requires_grad_(False)
            encoder.eval()

        in_dim = (embed_components or embed_dim) + proprio_dim
        self.input_norm = nn.BatchNorm1d(in_dim)
        layers: list[nn.Module] = []
        width = in_dim
        for h in hidden:
            layers += [nn.Linear(width, int(h)), nn.ReLU(), nn.Dropout(dropout)]
            width = int(h)
        self.mlp = nn.Sequential(*layers)
        self.head = GMMHead(width, action_dim, modes=modes, min_std=min_std, tanh_means=True)

        # The normaliser (persistent buffers: saved and loaded with the weights).
        self.register_buffer("proprio_mean", torch.zeros(proprio_dim))
        self.register_buffer("proprio_std", torch.ones(proprio_dim))
        self.register_buffer("action_low", -torch.ones(action_dim))
        self.register_buffer("action_high", torch.ones(action_dim))
        self.register_buffer("normaliser_fitted", torch.tensor(False))
        if embed_components:  # the projection (persistent: saved and loaded with the weights)
            self.register_buffer("embed_mean", torch.zeros(embed_dim))
            self.register_buffer("embed_std", torch.ones(embed_dim))
            self.register_buffer("embed_basis", torch.zeros(embed_dim, embed_components))
            self.register_buffer("projection_fitted", torch.tensor(False))
        self._act_generator: torch.Generator | None = None

    # -- modes and parameters ----------------------------------------------------------------
    @property
    def needs_image(self) -> bool:
        """Whether :meth:`act` reads ``obs["image"]`` (not for a proprio-only policy)."""
        return self.encoder is not None

    @property
    def encoder_mode(self) -> str:
        return "finetune" if self.finetune_encoder else "frozen"

    def train(self, mode: bool = True) -> BCPolicy:
        super().train(mode)
        if self.encoder is not None and not self.finetune_encoder:
            self.encoder.eval()  # a frozen encoder never leaves eval mode
        return self

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters the optimiser should hold: all but a frozen encoder's."""
        return [p for p in self.parameters() if p.requires_grad]

    # -- normaliser ----------------------------------------------------------------------------
    @torch.no_grad()
    def fit_normaliser(self, proprio, actions) -> None:
        """Store proprio mean/std and action min/max (per dimension) from the training data.

        ``proprio`` ``(N, proprio_dim)`` (``None`` when ``proprio_dim == 0``), ``actions``
        ``(N, action_dim)``: numpy arrays or tensors. Constant dimensions get std / half-range 1
        (they normalise to 0 and come back exactly).
        """
        actions_t = _as_tensor(actions, "actions", self.action_dim)
        if self.proprio_dim:
            proprio_t = _as_tensor(proprio, "proprio", self.proprio_dim)
            self.proprio_mean.copy_(proprio_t.mean(dim=0))
            std = proprio_t.std(dim=0, unbiased=False)
            self.proprio_std.copy_(torch.where(std < _TINY, torch.ones_like(std), std))
        self.action_low.copy_(actions_t.min(dim=0).values)
        self.action_high.copy_(actions_t.max(dim=0).values)
        self.normaliser_fitted.fill_(True)

    @torch.no_grad()
    def fit_projection(self, embeddings: torch.Tensor) -> None:
        """Store the mean, the spread and the first ``embed_components`` principal directions of the
        training embeddings ``(N, embed_dim)``, each column standardised first as the input
        normalisation would (a no-op without ``embed_components``):
        :func:`hrp_pipeline.policy.projection.principal_directions`."""
        if not self.embed_components:
            return
        x = _as_tensor(embeddings, "embeddings", self.embed_dim)
        for buffer, value in zip((self.embed_mean, self.embed_std, self.embed_basis),
                                 principal_directions(x, self.embed_components)):
            buffer.copy_(value.float())
        self.projection_fitted.fill_(True)

    def _action_centre_half(self) -> tuple[torch.Tensor, torch.Tensor]:
        centre = (self.action_high + self.action_low) / 2
        half = (self.action_high - self.action_low) / 2
        return centre, torch.where(half < _TINY, torch.ones_like(half), half)

    def normalise_action(self, action: torch.Tensor) -> torch.Tensor:
        """Env units -> ``[-1, 1]`` (the training data's min/max map to -1/1)."""
        centre, half = self._action_centre_half()
        return (action.float() - centre) / half

    def unnormalise_action(self, action: torch.Tensor) -> torch.Tensor:
        """``[-1, 1]`` -> env units (the inverse of :meth:`normalise_action`)."""
        centre, half = self._action_centre_half()
        return action * half + centre

    def normalise_proprio(self, proprio: torch.Tensor) -> torch.Tensor:
        return (proprio.float() - self.proprio_mean) / self.proprio_std

    def _require_fitted(self) -> None:
        if not bool(self.normaliser_fitted):
            raise RuntimeError("the policy's normaliser is not fitted: call fit_normaliser(proprio, actions) first")

    # -- the network ---------------------------------------------------------------------------
    def embed_images(self, images: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """``(B, 3, H, W)`` uint8 / [0, 1] images -> ``(B, D)``: resize, augment (training), encode."""
        if self.encoder is None:
            raise RuntimeError("this policy has no encoder: pass embeddings, not images")
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"expected (B, 3, H, W) images, got {tuple(images.shape)}")
        x = images_to_float(images)
        x = resize_square(x, self.image_size)
        if self.training and self.augment_config is not None:
            x = augment_images(x, generator, self.augment_config)
        if self.finetune_encoder:
            return self.encoder(self.encoder.normalise(x))
        with torch.no_grad():
            return self.encoder(self.encoder.normalise(x))

    @torch.no_grad()
    def embed_frozen(self, images: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` uint8 / [0, 1] images -> ``(B, D)`` float32 embeddings for acting, no
        augmentation; the encoder runs on chunks of :data:`EMBED_CHUNK` in one memory layout, so a
        row's embedding does not depend on ``B`` or on the other rows (bfloat16 weights with
        ``embed_bf16``)."""
        if self.encoder is None:
            raise RuntimeError("this policy has no encoder: pass embeddings, not images")
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"expected (B, 3, H, W) images, got {tuple(images.shape)}")
        encoder = self.encoder
        if self.embed_bf16:
            if not self._bf16_copy:
                import copy

                self._bf16_copy.append(copy.deepcopy(self.encoder).to(torch.bfloat16).eval())
            encoder = self._bf16_copy[0]
        was_training = encoder.training
        if was_training:  # (a module-tree walk: only when needed, this runs every step)
            encoder.eval()
        out = []
        try:
            for start in range(0, images.shape[0], EMBED_CHUNK):
                x = images[start : start + EMBED_CHUNK]
                if x.dtype == torch.uint8 and x.device.type == "cpu":
                    # Frames from the env or the demos: resized as uint8 (channels last, as they
                    # come), about 4x faster than in float32 on the CPU.
                    x = images_to_float(resize_square(x, self.image_size))
                else:
                    x = resize_square(images_to_float(x), self.image_size)
                n = x.shape[0]
                if n < EMBED_CHUNK:
                    x = torch.cat([x, x[-1:].expand(EMBED_CHUNK - n, -1, -1, -1)])
                # One memory layout for every chunk: frames come channels-last, and a padded chunk
                # (cat with an expanded row) comes out contiguous; the patch convolution rounds a
                # row differently in the two layouts (docs/design.md, "Acting on many observations").
                x = self.encoder.normalise(x.contiguous())  # float32, the encoder's mean/std buffers
                if self.embed_bf16:
                    x = x.to(torch.bfloat16)
                out.append(encoder(x)[:n].float())
        finally:
            if was_training:
                encoder.train()
        return torch.cat(out) if out else torch.zeros(0, self.embed_dim)

    def _head_inputs(self, embedding: torch.Tensor, proprio: torch.Tensor | None) -> torch.Tensor:
        """What the input normalisation reads: the embedding (standardised and projected, with ``embed_components``)
        and the normalised proprio, side by side, as float32."""
        x = embedding.float()
        if self.embed_components:
            if not bool(self.projection_fitted):
                raise RuntimeError("the policy's projection is not fitted: call fit_projection(embeddings) first")
            x = ((x - self.embed_mean) / self.embed_std) @ self.embed_basis
        if self.proprio_dim:
            x = torch.cat([x, self.normalise_proprio(proprio).to(x.device)], dim=1)
        return x

    def features(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """The MLP's output ``(B, hidden[-1])`` for a batch (embedding or image, plus proprio)."""
        if self.embed_dim == 0:
            rows = batch[PROPRIO].shape[0]
            embedding = torch.zeros(rows, 0, device=self.action_low.device)
        elif self.finetune_encoder or EMBEDDING not in batch:
            if IMAGE not in batch:
                wanted = "image" if self.finetune_encoder else "embedding or image"
                raise KeyError(f"the batch needs {wanted!r} ({self.encoder_mode} encoder); it has {sorted(batch)}")
            embedding = self.embed_images(batch[IMAGE], generator)
        else:
            embedding = batch[EMBEDDING]
            if embedding.ndim != 2 or embedding.shape[1] != self.embed_dim:
                raise ValueError(f"expected embeddings (B, {self.embed_dim}), got {tuple(embedding.shape)}")
        x = self.input_norm(self._head_inputs(embedding, batch.get(PROPRIO)))
        if self.embed_dropout and self.training:  # (no draws at 0: the same batches, masks and weights)
            width = self.embed_components or self.embed_dim
            dropped = nn.functional.dropout(x[:, :width], self.embed_dropout, training=True)
            x = torch.cat([dropped, x[:, width:]], dim=1)
        return self.mlp(x)

    def forward(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None
                ) -> tuple[torch.Tensor, dict[str, float]]:
        """The loss: mean negative log-likelihood of the normalised actions; info ``{"nll": ...}``."""
        self._require_fitted()
        if generator is None and AUG_SEED in batch:
            generator = torch.Generator().manual_seed(int(batch[AUG_SEED].reshape(-1)[0]))
        target = self.normalise_action(batch[ACTION])
        nll = -self.head.log_prob(self.features(batch, generator), target).mean()
        return nll, {"nll": float(nll.detach())}

    def loss(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None
             ) -> tuple[torch.Tensor, dict[str, float]]:
        """Same as ``self(batch)``: ``(loss, {"nll": loss})``. ``generator`` drives augmentation."""
        return self(batch, generator)

    # -- acting --------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Start an episode: clear per-episode state (none yet); ``seed`` reseeds :meth:`act`'s draws."""
        if seed is not None:
            self._act_generator = torch.Generator().manual_seed(int(seed))

    def act(self, obs: Mapping[str, np.ndarray], generator: torch.Generator | None = None,
            mode: str = "sample") -> np.ndarray:
        """One action for one observation: :meth:`act_batch` of one row (same action as in any batch).

        ``obs`` holds ``image`` ``(S, S, 3)`` uint8 (or ``embedding`` ``(D,)`` in frozen mode)
        and ``proprio`` ``(proprio_dim,)``. The mode is drawn from the mixing distribution
        (``mode="sample"``) or is the most likely one (``"most_likely"``), with ``generator``
        (else the one :meth:`reset` seeded, else torch's global one). Returns the action in the
        env's units, clipped to :data:`ACTION_BOUNDS`, as ``(action_dim,)`` float32.
        """
        return self.act_batch([obs], [generator if generator is not None else self._act_generator], mode)[0]

    def act_batch(self, observations: Sequence[Mapping[str, np.ndarray]],
                  generators: Sequence[torch.Generator | None], mode: str = "sample") -> np.ndarray:
        """``(n, action_dim)`` float32 actions for ``n`` observations, row ``i`` drawn with
        ``generators[i]`` (``None``: torch's global generator): eval mode, no grad, a low-noise
        GMM sample per row. A row's action depends on its observation and generator only, not on
        the batch (docs/design.md). The module's train/eval mode is restored afterwards."""
        self._require_fitted()
        if len(generators) != len(observations):
            raise ValueError(f"{len(observations)} observations but {len(generators)} generators")
        if not observations:
            return np.zeros((0, self.action_dim), np.float32)
        device = self.action_low.device
        was_training = self.training
        if was_training:
            self.eval()
        try:
            with torch.no_grad():
                rows: dict[str, torch.Tensor] = {}
                if self.embed_dim == 0:
                    pass
                elif all(EMBEDDING in o for o in observations) and not self.finetune_encoder:
                    rows[EMBEDDING] = torch.as_tensor(np.stack([np.asarray(o[EMBEDDING]) for o in observations]),
                                                      dtype=torch.float32, device=device)
                else:
                    images = [np.asarray(o[IMAGE]) for o in observations]
                    for image in images:
                        if image.ndim != 3 or image.shape[2] != 3:
                            raise ValueError(f"obs['image'] must be (S, S, 3), got {image.shape}")
                    x = torch.from_numpy(np.ascontiguousarray(np.stack(images))).permute(0, 3, 1, 2).to(device)
                    rows[EMBEDDING] = self.embed_frozen(x)
                if self.proprio_dim:
                    rows[PROPRIO] = torch.as_tensor(np.stack([np.asarray(o[PROPRIO]) for o in observations]),
                                                    dtype=torch.float32, device=device)
                params = self._chunked_params(rows, len(observations))
                actions = []
                for i, generator in enumerate(generators):  # each row's own draws
                    sample = self.head.draw(GMMParams(*(p[i : i + 1] for p in params)), generator, mode)
                    actions.append(self.unnormalise_action(sample)[0].clamp(*ACTION_BOUNDS))
        finally:
            if was_training:
                self.train()
        return torch.stack(actions).cpu().numpy().astype(np.float32)

    def _chunked_params(self, rows: Mapping[str, torch.Tensor], n: int) -> GMMParams:
        """The GMM's low-noise params for ``n`` rows, computed on chunks of :data:`EMBED_CHUNK`
        rows (the last padded), so each row's values do not depend on ``n``."""
        out = []
        for start in range(0, n, EMBED_CHUNK):
            chunk = {k: v[start : start + EMBED_CHUNK] for k, v in rows.items()}
            m = min(EMBED_CHUNK, n - start)
            chunk = {k: torch.cat([v, v[-1:].expand(EMBED_CHUNK - m, *v.shape[1:])]) if m < EMBED_CHUNK else v
                     for k, v in chunk.items()}
            embedding = chunk[EMBEDDING] if self.embed_dim else torch.zeros(EMBED_CHUNK, 0, device=self.action_low.device)
            params = self.head.params(self.mlp(self.input_norm(self._head_inputs(embedding, chunk.get(PROPRIO)))),
                                      low_noise=True)
            out.append(GMMParams(*(p[:m] for p in params)))
        return GMMParams(*(torch.cat([o[j] for o in out]) for j in range(3)))
