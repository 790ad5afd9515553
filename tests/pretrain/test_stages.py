"""base-encoder and pretrain through the CLI, including the paper preset at a tiny step count."""

import json

import pytest
import torch
from typer.testing import CliRunner

from hrp_pipeline.encoders.checkpoints import load_encoder, read_native_metadata
from hrp_pipeline.encoders.vit import vit
from stages.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    """A tiny ingest -> detect -> extract run to train on."""
    import yaml

    from tests.conftest import REPO

    root = tmp_path_factory.mktemp("pretrain")
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["future_offset"] = 10
    params["ingest"]["synthetic"].update(n_clips=2, frames_per_clip=32)
    params["detect"].update(workers=1, cache_dir=str(root / "cache"))
    params["extract"].update(workers=1)
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    for stage, args in (("ingest", ["--out", root / "clips"]),
                        ("detect", ["--clips", root / "clips", "--out", root / "dets", "--metrics", root / "d.json"]),
                        ("extract", ["--clips", root / "clips", "--detections", root / "dets", "--out", root / "labels",
                                     "--metrics", root / "l.json", "--qa", root / "q.json"])):
        result = runner.invoke(app, [stage, "--params", str(root / "params.yaml"), *map(str, args)])
        assert result.exit_code == 0, result.output
    return root, params


def write(root, params, **sections):
    import yaml

    merged = {**params, **{k: {**params.get(k, {}), **v} if isinstance(v, dict) else v for k, v in sections.items()}}
    path = root / "run.yaml"
    path.write_text(yaml.safe_dump(merged))
    return str(path)


def test_mae_base_encoder_then_hrp_pretrain(labelled, tmp_path):
    root, params = labelled
    p = write(root, params, encoder={"init": "mae", "image_size": 32, "bf16": False,
                                     "mae": {**params["encoder"]["mae"], "steps": 3, "batch_size": 4}},
              pretrain={"steps": 3, "batch_size": 4, "bf16": False})
    result = runner.invoke(app, ["base-encoder", "--params", p, "--clips", str(root / "clips"),
                                 "--out", str(tmp_path / "base"), "--plots", str(tmp_path / "live-base")])
    assert result.exit_code == 0, result.output
    meta = read_native_metadata(tmp_path / "base")
    assert meta["source"]["init"] == "mae" and meta["arch"]["image_size"] == 32
    # The precision is printed before the work and recorded with the output.
    assert "base_encoder: MAE pre-training in float32 (cpu: " in result.output
    assert meta["source"]["precision"] == "float32"
    assert (tmp_path / "live-base" / "plots" / "metrics" / "train" / "mae.tsv").exists()
    result = runner.invoke(app, ["pretrain", "--params", p, "--base", str(tmp_path / "base"), "--labels",
                                 str(root / "labels"), "--clips", str(root / "clips"), "--out", str(tmp_path / "hrp"),
                                 "--plots", str(tmp_path / "live-hrp")])
    assert result.exit_code == 0, result.output
    base, hrp = load_encoder(tmp_path / "base", "native"), load_encoder(tmp_path / "hrp", "native")
    changed = [k for k, v in base.state_dict().items() if not torch.equal(v, hrp.state_dict()[k])]
    assert changed and all(".norm" in k or k.startswith("norm") for k in changed)  # LayerNorms only
    curves = (tmp_path / "live-hrp" / "plots" / "metrics" / "train")
    assert {p.name for p in curves.iterdir()} >= {"loss.tsv", "contact_l2.tsv", "hand_l2.tsv", "object_l2.tsv"}
    source = json.loads((tmp_path / "hrp" / "encoder.json").read_text())["source"]
    assert source["finetune_scheme"] == "layernorm" and source["precision"] == "float32"
    assert "pretrain: HRP fine-tuning in float32" in result.output


@pytest.mark.slow
def test_paper_preset_vit_b16_at_224_from_a_public_mae_checkpoint(labelled, tmp_path):
    """ViT-B/16 at 224 from an MAE-layout checkpoint, the paper's lambdas, LayerNorm-only, its CLS embedding,
    2 steps."""
    root, params = labelled
    torch.manual_seed(0)
    state = vit("base", image_size=224).state_dict()
    state.update({"mask_token": torch.zeros(1, 1, 512), "decoder_embed.weight": torch.zeros(512, 768)})
    torch.save({"model": state}, tmp_path / "mae_pretrain_vit_base.pth")
    p = write(root, params, encoder={"init": "checkpoint", "checkpoint": str(tmp_path / "mae_pretrain_vit_base.pth"),
                                     "format": "mae", "image_size": 224, "pool": "cls"},
              pretrain={"steps": 2, "batch_size": 2, "image_size": 224},
              lambda_ct=0.005, lambda_hand=0.5, lambda_obj=0.05, finetune_scheme="layernorm")
    result = runner.invoke(app, ["base-encoder", "--params", p, "--clips", str(root / "clips"),
                                 "--out", str(tmp_path / "base")])
    assert result.exit_code == 0, result.output
    assert read_native_metadata(tmp_path / "base")["arch"]["embed_dim"] == 768
    result = runner.invoke(app, ["pretrain", "--params", p, "--base", str(tmp_path / "base"), "--labels",
                                 str(root / "labels"), "--clips", str(root / "clips"), "--out", str(tmp_path / "hrp"),
                                 "--plots", str(tmp_path / "live")])
    assert result.exit_code == 0, result.output
    hrp = load_encoder(tmp_path / "hrp", "native")
    assert hrp.image_size == 224 and hrp.pool == "cls" and hrp.out_dim == 768  # the paper's CLS embedding
