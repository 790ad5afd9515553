"""Checkpoint files as people download them: OpenAI's TorchScript archives and training checkpoints.

The TorchScript archives are written here by ``torch.jit.save`` itself (scripted and traced) from
a small module with OpenAI CLIP's attribute names, in float16 as OpenAI ships them; the
reference is the plain-state-dict route (``torch.save(module.state_dict())``, format ``clip``),
itself checked against ``ref_clip_forward``. The training checkpoints have MAE's
``{'model', 'optimizer', 'epoch', 'scaler', 'args'}`` layout with an ``argparse.Namespace``
holding numpy numbers. Refusals are checked with files whose loading would run code, with a
control showing that an unrestricted load does run it. What these cannot show: the byte layout
of archives written by the torch 1.7 that made OpenAI's files (the zip layout and pickle
protocol are the same; the real ``ViT-B-16.pt`` is not available offline here).
"""

from __future__ import annotations

import argparse
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from hrp_pipeline.encoders import CheckpointError, load_encoder
from hrp_pipeline.checkpoint_files import TorchScriptState, read_checkpoint, read_torchscript
from tests.encoders.test_checkpoints import (
    CASES,
    DEPTH,
    DIM,
    HEADS,
    IMAGE,
    PATCH,
    _Payload,
    clip_visual_state,
    output,
    save,
    timm_state,
)
from tests.encoders.test_vit import assert_close, images, ref_forward

TEXT_WIDTH, CONTEXT, VOCAB = 64, 77, 100


# ---------------------------------------------------------------------------------------------
# A CLIP model with OpenAI's names (clip/model.py), small.
# ---------------------------------------------------------------------------------------------
class ResidualAttentionBlock(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(width, HEADS)
        self.ln_1 = nn.LayerNorm(width)
        self.mlp = nn.Sequential()
        self.mlp.add_module("c_fc", nn.Linear(width, 4 * width))
        self.mlp.add_module("c_proj", nn.Linear(4 * width, width))
        self.ln_2 = nn.LayerNorm(width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (L, B, D), as OpenAI's
        y = self.ln_1(x)
        x = x + self.attn(y, y, y, need_weights=False)[0]
        h = self.mlp.c_fc(self.ln_2(x))
        return x + self.mlp.c_proj(h * torch.sigmoid(1.702 * h))


class Transformer(nn.Module):
    def __init__(self, width: int, layers: int) -> None:
        super().__init__()
        self.resblocks = nn.Sequential(*[ResidualAttentionBlock(width) for _ in range(layers)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.resblocks(x)


class VisualTower(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, DIM, PATCH, PATCH, bias=False)
        self.class_embedding = nn.Parameter(torch.zeros(DIM))
        self.positional_embedding = nn.Parameter(torch.zeros(1 + (IMAGE // PATCH) ** 2, DIM))
        self.ln_pre = nn.LayerNorm(DIM)
        self.transformer = Transformer(DIM, DEPTH)
        self.ln_post = nn.LayerNorm(DIM)
        self.proj = nn.Parameter(torch.zeros(DIM, 48))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv1(x).flatten(2).transpose(1, 2)
        x = torch.cat([self.class_embedding.to(x.dtype).expand(x.shape[0], 1, -1), x], dim=1)
        x = self.ln_pre(x + self.positional_embedding.to(x.dtype))
        x = self.transformer(x.transpose(0, 1)).transpose(0, 1)
        return self.ln_post(x[:, 0])


class CLIP(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.input_resolution = IMAGE
        self.context_length = CONTEXT
        self.vocab_size = VOCAB
        self.visual = VisualTower()
        self.transformer = Transformer(TEXT_WIDTH, 1)
        self.token_embedding = nn.Embedding(VOCAB, TEXT_WIDTH)
        self.positional_embedding = nn.Parameter(torch.zeros(CONTEXT, TEXT_WIDTH))
        self.ln_final = nn.LayerNorm(TEXT_WIDTH)
        self.text_projection = nn.Parameter(torch.zeros(TEXT_WIDTH, 48))
        self.logit_scale = nn.Parameter(torch.ones([]))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.visual(image)


def clip_module(seed: int = 0) -> CLIP:
    """The module with ``clip_visual_state``'s visual weights and random text weights, in fp16."""
    model = CLIP()
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for name, param in model.named_parameters():
            if not name.startswith("visual."):
                param.copy_(0.1 * torch.randn(param.shape, generator=g))
    visual = clip_visual_state(seed)
    model.visual.load_state_dict(visual, strict=True)
    return model.half().eval()


def write_archive(path: Path, how: str) -> Path:
    model = clip_module()
    scripted = torch.jit.script(model) if how == "script" else torch.jit.trace(model.float(), images()).half()
    torch.jit.save(scripted, str(path))
    return path


# ---------------------------------------------------------------------------------------------
# TorchScript archives.
# ---------------------------------------------------------------------------------------------
# torch.jit.script / trace / load warn that TorchScript is deprecated: they make the test files.
jit_warnings = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::torch.jit.TracerWarning")


@pytest.mark.slow  # compiling the module: about 4 s each
@jit_warnings
@pytest.mark.parametrize("how", ["script", "trace"])
def test_clip_torchscript_archive_loads_like_its_state_dict(tmp_path, how):
    archive = write_archive(tmp_path / "ViT-B-16.pt", how)
    read = read_torchscript(archive)
    reference = torch.jit.load(str(archive)).state_dict()  # our own file: safe to run here
    assert set(read.tensors) == set(reference)
    for key, value in reference.items():
        assert read.tensors[key].dtype == torch.float16 and torch.equal(read.tensors[key], value), key
    # Tracing keeps no Python ints; scripting keeps OpenAI's three as attributes.
    expected_attributes = {"input_resolution": IMAGE, "context_length": CONTEXT, "vocab_size": VOCAB}
    assert read.attributes == (expected_attributes if how == "script" else {})

    model = load_encoder(archive, "clip")
    plain = load_encoder(save(clip_module().state_dict(), tmp_path / "clip_state.pt"), "clip")
    x = images()
    torch.testing.assert_close(output(model, x), output(plain, x), atol=0, rtol=0)
    assert model.arch == plain.arch
    assert model.load_report.dropped == plain.load_report.dropped
    assert "visual.proj" in model.load_report.dropped and "token_embedding.weight" in model.load_report.dropped
    assert set(model.load_report.ignored) == set(expected_attributes if how == "script" else ())
    # ... and both match OpenAI's forward (fp16 weights, computed in float64 here).
    visual = {k: v.half().float() for k, v in clip_visual_state().items()}
    from tests.encoders.test_checkpoints import ref_clip_forward

    assert_close(output(model, x), ref_clip_forward(x, visual, HEADS))


def _fake_archive(path: Path, data: bytes) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("archive/data.pkl", data)
        archive.writestr("archive/constants.pkl", pickle.dumps((), protocol=2))
        archive.writestr("archive/version", "3\n")
    return path


def test_torchscript_archive_with_other_globals_is_refused_without_running_them(tmp_path):
    marker = tmp_path / "ran"
    data = pickle.dumps(_Payload(marker), protocol=2)
    path = _fake_archive(tmp_path / "ViT-B-16.pt", data)
    with pytest.raises(CheckpointError, match=r"refused without running.*_touch"):
        load_encoder(path, "clip")
    assert not marker.exists()
    # Hidden inside a module's attributes (found after a valid global) it is refused as well.
    holder = pickle.dumps({"weight": torch.zeros(2)}, protocol=2)  # torch.save-style globals
    with pytest.raises(CheckpointError, match="not allowed"):
        read_torchscript(_fake_archive(tmp_path / "b.pt", holder))
    with pytest.raises(CheckpointError, match="os.system"):
        read_torchscript(_fake_archive(tmp_path / "c.pt", b"\x80\x02cos\nsystem\nX\x04\x00\x00\x00trueq\x00\x85R."))
    assert not marker.exists()
    # Control: unpickling it without the restriction runs the code (so the checks above can fail).
    pickle.loads(data)
    assert marker.exists()


class _Stateful(nn.Module):
    """Its scripted ``__setstate__`` runs inside ``torch.jit.load`` and changes ``flag``."""

    def __init__(self) -> None:
        super().__init__()
        self.flag = torch.zeros(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.flag

    @torch.jit.export
    def __getstate__(self):
        return (self.flag, self.training)

    @torch.jit.export
    def __setstate__(self, state: tuple[torch.Tensor, bool]) -> None:
        self.flag = state[0] + 1.0
        self.training = state[1]


@jit_warnings
def test_scripted_setstate_is_refused_not_run(tmp_path):
    path = tmp_path / "stateful.pt"
    torch.jit.save(torch.jit.script(_Stateful()), str(path))
    with pytest.raises(CheckpointError, match="__getstate__"):
        load_encoder(path, "clip")
    # Control: torch.jit.load runs the archive's code.
    assert torch.jit.load(str(path)).flag.item() == 1.0


# ---------------------------------------------------------------------------------------------
# Training checkpoints (MAE's main_pretrain.py layout).
# ---------------------------------------------------------------------------------------------
def mae_args(**changes) -> argparse.Namespace:
    return argparse.Namespace(**{
        "batch_size": 64, "epochs": 400, "model": "mae_vit_base_patch16", "input_size": 224, "mask_ratio": 0.75,
        "norm_pix_loss": True, "weight_decay": 0.05, "lr": None, "blr": np.float64(1.5e-4), "min_lr": 0.0,
        "warmup_epochs": 40, "data_path": "/datasets/ego4d", "output_dir": "./output_dir", "device": "cuda",
        "seed": np.int64(0), "resume": "", "accum_iter": 1, "dtype": np.dtype("float32"), **changes,
    })


def training_checkpoint(model_state: dict, args: object) -> dict:
    first = next(iter(model_state.values()))
    return {
        "model": model_state,
        "optimizer": {"state": {0: {"step": torch.tensor(10.0), "exp_avg": torch.zeros_like(first)}},
                      "param_groups": [{"lr": 1e-4, "betas": (0.9, 0.95), "weight_decay": 0.05, "params": [0]}]},
        "epoch": 399,
        "scaler": {"scale": 65536.0, "growth_factor": 2.0, "backoff_factor": 0.5, "growth_interval": 2000,
                   "_growth_tracker": 17},
        "args": args,
    }


@pytest.mark.parametrize("fmt", ["mae", "vc1", "mvp"])
def test_training_checkpoint_loads_like_the_state_dict(tmp_path, fmt):
    state, extras = timm_state(), CASES[fmt][1]
    path = save(training_checkpoint({**state, **extras}, mae_args()), tmp_path / "checkpoint-399.pth")
    model = load_encoder(path, fmt)
    plain = load_encoder(save({"model": {**state, **extras}}, tmp_path / "plain.pth"), fmt)
    x = images()
    torch.testing.assert_close(output(model, x), output(plain, x), atol=0, rtol=0)
    assert_close(output(model, x), ref_forward(x, state, HEADS))
    assert model.load_report.ignored == ("args", "epoch", "optimizer", "scaler")
    assert plain.load_report.ignored == ()
    assert set(model.load_report.dropped) == set(extras)


def test_training_checkpoint_written_under_numpy_1(tmp_path):
    """numpy 1 pickled its scalars as numpy.core.multiarray.scalar (2021-23 checkpoints)."""
    path = save(training_checkpoint(timm_state(), mae_args()), tmp_path / "new.pth")
    old = tmp_path / "old.pth"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(old, "w") as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename.endswith("data.pkl"):
                assert b"numpy._core.multiarray" in data
                data = data.replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
            dst.writestr(info, data)
    args = read_checkpoint(old)["args"]
    assert args.blr == np.float64(1.5e-4) and args.dtype == np.dtype("float32")
    load_encoder(old, "mae")


def test_training_checkpoint_with_anything_else_is_refused(tmp_path):
    marker = tmp_path / "ran"
    # A Namespace is allowed, its contents are still checked:
    path = save(training_checkpoint(timm_state(), mae_args(hook=_Payload(marker))), tmp_path / "a.pth")
    with pytest.raises(CheckpointError, match=r"weights_only.*_touch"):
        load_encoder(path, "mae")
    assert not marker.exists()
    path = save(training_checkpoint(timm_state(), mae_args(output_dir=Path("out"))), tmp_path / "b.pth")
    with pytest.raises(CheckpointError, match=r"pathlib"):
        load_encoder(path, "mae")
    path = save(training_checkpoint(timm_state(), mae_args(mean=np.zeros(3))), tmp_path / "c.pth")
    with pytest.raises(CheckpointError, match=r"refused"):
        load_encoder(path, "mae")
    # The raw formats still want a bare state dict.
    path = save(training_checkpoint(timm_state(), mae_args()), tmp_path / "d.pth")
    with pytest.raises(CheckpointError, match="use format 'mae'"):
        load_encoder(path, "dino")


@jit_warnings
def test_read_checkpoint_kinds(tmp_path):
    archive = write_archive(tmp_path / "clip.pt", "script")
    assert isinstance(read_checkpoint(archive), TorchScriptState)
    state = timm_state()
    assert set(read_checkpoint(save(state, tmp_path / "s.safetensors"))) == set(state)
