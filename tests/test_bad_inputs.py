"""A user's mistake ends in one line naming it (exit code 1), before work starts, nothing written.

Beside each stage's own tests of its inputs (tests/*/test_stage.py) and the params checks of
tests/test_cli.py, the cases here cross stages: the 100DOH checkpoint checked in the main process
before the first frame (with worker processes too), a damaged store named as damaged, params that
are not YAML or not a mapping, values of the wrong type or out of their declared range, malformed
options, an output path that is a file, and the safety net under them all (an unexpected error in
one line, its traceback on request).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import typer
import yaml
from typer.testing import CliRunner

from stages.cli import app
from stages.common import TRACEBACK_ENV, one_line_errors
from tests.conftest import REPO

from tests.detect.test_doh_detector import doh_params, short, write_checkpoint
from tests.detect.test_stage import project  # noqa: F401 - the stage fixture


def one_line(result) -> str:
    """The one error line (progress bars that had started may stand before it), no traceback."""
    lines = [line for line in result.output.strip().splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error: ")]
    assert result.exit_code == 1 and len(errors) == 1 and lines[-1] == errors[0], result.output
    assert "Traceback" not in result.output and not any(line.startswith("  File ") for line in lines)
    return errors[0]


def _wrong_keys(path):
    torch.save({"model": {"foo.weight": torch.zeros(2)}, "pooling_mode": "align"}, path)


def _truncated(path):
    write_checkpoint(path)
    path.write_bytes(path.read_bytes()[:4096])


def _not_a_checkpoint(path):
    path.write_text("this is a README, saved under the checkpoint's name\n")


@pytest.mark.parametrize("make, message", [
    (_wrong_keys, "checkpoint does not match the 100DOH HandObjectNet: missing keys"),
    (_truncated, "is not a readable torch checkpoint (damaged or truncated? download it again)"),
    (_not_a_checkpoint, "is not a readable torch checkpoint"),
])
def test_a_bad_doh_checkpoint_is_one_line_before_the_first_frame(project, make, message):
    root, setup, detect = project
    params = setup(ingest=short(2), detect={**doh_params(), "workers": 2})
    (root / "models").mkdir(exist_ok=True)
    make(root / "models" / "doh.pth")
    line = one_line(detect(params))
    assert message in line and "doh.pth" in line
    assert not (root / "dets").exists() and not (root / ".cache").exists()  # nothing written, no cache entry


def test_a_damaged_clip_store_is_named_with_the_command_that_rebuilds_it(project):
    root, setup, detect = project
    params = setup(ingest=short(1))
    (root / "clips" / "manifest.parquet").write_bytes(b"PAR1 damaged")
    line = one_line(detect(params))
    assert "manifest.parquet" in line and "dvc repro" in line
    assert not (root / "dets").exists()


def test_a_damaged_frame_shard_is_named_as_damaged_from_a_worker_process(project):
    root, setup, detect = project
    params = setup(ingest=short(2), detect={"detector": "classical", "workers": 2})
    shard = max((p for p in (root / "clips" / "frames.zarr").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    line = one_line(detect(params))
    assert "frames.zarr is damaged" in line and "hrp-pipeline verify --repair" in line
    assert not (root / "dets").exists()


# --- params and options: one line, before any work, whichever stage reads them ---------------------

def _params(tmp_path, edit) -> Path:
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    edit(params)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def _invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


_STAGE_ARGS = {"train-policy": ["--encoder", "enc"]}  # besides --params and --out


@pytest.mark.parametrize("stage, edit, message", [
    ("detect", lambda p: p.update(detect="abc"), "detect must be a mapping of keys to values, got 'abc'"),
    ("extract", lambda p: p["extract"].update(max_wrist_jump="lots"),
     "extract.max_wrist_jump must be a number, got 'lots'"),
    ("extract", lambda p: p["extract"].update(smoothing_polyorder=-1), "smoothing_polyorder must be >= 0, got -1"),
    ("train-policy", lambda p: p["policy"].update(lr=-1), "lr must be positive, got -1.0"),
    ("train-policy", lambda p: p["policy"].update(hidden=[0]), "hidden must be layer widths >= 1, got (0,)"),
    ("train-policy", lambda p: p["policy"].update(dropout=1.5), "dropout must be in [0, 1), got 1.5"),
    ("demos", lambda p: p["sim"].update(camera="bogus"), "camera must be one of top_cap2, topview"),
    ("demos", lambda p: p["sim"].update(seed=-1), "seed must be >= 0, got -1"),
    ("base-encoder", lambda p: p["encoder"]["mae"].update(decoder_heads=3),
     "decoder_heads (3) must divide decoder_dim (128)"),
    ("base-encoder", lambda p: p["encoder"].update(image_size=0), "image_size must be >= 16, got 0"),
])
def test_a_bad_param_is_one_line_naming_the_key(tmp_path, stage, edit, message):
    params = _params(tmp_path, edit)
    extra = [tmp_path / a if a == "enc" else a for a in _STAGE_ARGS.get(stage, [])]
    assert message in one_line(_invoke(stage, "--params", params, "--out", tmp_path / "out", *extra))
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, message", [
    ("ingest: {fps: [1,\n", "is not valid YAML at line"),
    ("\tingest: {}\n", "is not valid YAML"),
])
def test_a_params_file_that_is_not_yaml_is_one_line(tmp_path, text, message):
    path = tmp_path / "params.yaml"
    path.write_text(text)
    assert message in one_line(_invoke("demos", "--params", path, "--out", tmp_path / "out"))
    path.write_bytes(b"\xff\xfe\x00binary")
    assert "is not a text file (YAML)" in one_line(_invoke("demos", "--params", path, "--out", tmp_path / "out"))


def test_bad_command_options_are_one_line_before_work(tmp_path):
    params = REPO / "params.yaml"
    line = one_line(_invoke("evaluate", "--params", params, "--encoder", "base", "--metrics", tmp_path / "m.json"))
    assert "--encoder 'base': expected name=path" in line
    for stage in ("evaluate", "probe"):  # a reference row's name would replace the user's encoder in the tables
        line = one_line(_invoke(stage, "--params", params, "--encoder", f"random={tmp_path}",
                                "--metrics", tmp_path / "m.json"))
        assert "--encoder 'random=" in line and "'random' names a reference row (proprio, random, pose)" in line
    line = one_line(_invoke("train-policy", "--params", params, "--encoder", tmp_path, "--out", tmp_path / "out",
                            "--reference", "bogus"))
    assert "--reference must be one of proprio, random, pose, got 'bogus'" in line
    line = one_line(_invoke("train-policy", "--params", params, "--encoder", tmp_path, "--out", tmp_path / "out",
                            "--task", "hammer-v3", "--task", "hammer-v3"))
    assert "--task: tasks must be distinct names of" in line
    assert not (tmp_path / "out").exists()


def test_a_text_file_as_encoder_checkpoint_is_one_line(tmp_path):
    checkpoint = tmp_path / "mae.pth"
    checkpoint.write_text("not a checkpoint\n")
    params = _params(tmp_path, lambda p: p["encoder"].update(init="checkpoint", checkpoint=str(checkpoint),
                                                             format="mae"))
    assert "mae.pth" in one_line(_invoke("base-encoder", "--params", params, "--out", tmp_path / "out"))
    checkpoint.write_bytes(b"")  # empty: torch raised EOFError, which click printed as just "Aborted."
    assert "is not a readable torch checkpoint" in one_line(_invoke("base-encoder", "--params", params, "--out",
                                                                    tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_an_output_path_that_is_a_file_is_one_line_before_work(project):
    root, setup, detect = project
    params = setup(ingest=short(1))
    (root / "dets").write_text("a file where the output folder goes\n")
    assert "is a file, not a folder" in one_line(detect(params))
    assert (root / "dets").read_text().startswith("a file")


def test_missing_synthetic_backgrounds_are_one_line_before_the_first_clip(tmp_path):
    params = _params(tmp_path, lambda p: p["ingest"]["synthetic"].update(backgrounds=str(tmp_path / "photos")))
    line = one_line(_invoke("ingest", "--params", params, "--out", tmp_path / "clips"))
    assert "ingest.synthetic.backgrounds" in line and "is not a folder" in line
    assert not (tmp_path / "clips").exists()


def test_a_damaged_metrics_file_is_named_by_show_results(tmp_path):
    metrics = tmp_path / "eval.json"
    metrics.write_text("{not json")
    line = one_line(_invoke("show-results", "--metrics", metrics, "--probe", tmp_path / "none.json"))
    assert "eval.json is damaged (not a JSON file" in line


def test_an_unexpected_error_is_one_line_and_the_traceback_on_request(monkeypatch):
    def boom() -> None:
        raise KeyError(101)

    app = typer.Typer()
    app.command("boom")(one_line_errors(boom))
    app.command("other")(lambda: None)
    result = CliRunner().invoke(app, ["boom"])
    assert one_line(result) == f"error: KeyError: 101 (unexpected: {TRACEBACK_ENV}=1 shows the traceback)"
    monkeypatch.setenv(TRACEBACK_ENV, "1")
    result = CliRunner().invoke(app, ["boom"])
    assert isinstance(result.exception, KeyError)


def test_inputs_from_different_runs_are_one_line_not_silently_wrong_labels(project):
    """Detections made on other clips (same ids, other frames: a re-ingest with another seed) are
    refused by extract, and labels made from other clips by pretrain's dataset, before any work."""
    from hrp_pipeline.contract import MismatchedInputsError
    from hrp_pipeline.pretrain.dataset import AffordanceDataset
    from tests.detect.test_stage import run

    root, setup, detect = project
    params = setup(n_clips=1)
    assert detect(params).exit_code == 0
    extract = ("extract", "--params", params, "--clips", root / "clips", "--detections", root / "dets",
               "--metrics", root / "metrics" / "labels.json", "--qa", root / "metrics" / "qa.json")
    assert run(*extract, "--out", root / "labels").exit_code == 0
    AffordanceDataset(root / "labels", root / "clips")  # the same run: fine

    other = yaml.safe_load(Path(params).read_text())
    other["ingest"]["synthetic"]["seed"] = 7
    Path(params).write_text(yaml.safe_dump(other))
    assert run("ingest", "--params", params, "--out", root / "clips").exit_code == 0  # same ids, other frames
    line = one_line(run(*extract, "--out", root / "labels-2"))
    assert "dets" in line and "other frames of clip 'synth-00000'" in line and "dvc repro detect" in line
    assert not (root / "labels-2").exists()
    with pytest.raises(MismatchedInputsError, match=r"other frames of clip 'synth-00000'.*dvc repro extract"):
        AffordanceDataset(root / "labels", root / "clips")


def test_an_unknown_camera_is_one_line_and_leaves_no_folder(tmp_path):
    result = CliRunner().invoke(app, ["show-cameras", "--camera", "top_cap3", "--out", str(tmp_path / "cams")])
    line = one_line(result)
    assert "unknown camera 'top_cap3'" in line and "top_cap2" in line
    assert not (tmp_path / "cams").exists()


def test_train_policy_checks_its_demos_and_encoder_before_any_worker(tmp_path):
    """What every worker would read is checked in the command first: missing demos, then a folder
    that is no native encoder, each one line, no output folder."""
    base = ["train-policy", "--params", str(REPO / "params.yaml"), "--out", str(tmp_path / "policies"),
            "--task", "assembly-v3", "--task", "hammer-v3"]
    line = one_line(CliRunner().invoke(app, [*base, "--encoder", str(tmp_path / "enc"), "--demos", str(tmp_path / "demos")]))
    assert "assembly-v3.zarr does not exist" in line
    demos = tmp_path / "demos"
    from hrp_pipeline import zarr_stores
    import numpy as np
    for task in ("assembly-v3", "hammer-v3"):
        zarr_stores.write_demos(zarr_stores.demos_path(demos, task), np.zeros((2, 8, 8, 3), np.uint8),
                                np.zeros((2, 4)), np.zeros((2, 4)), np.array([2]), np.zeros((2, 39)), {"task": task})
    (tmp_path / "enc").mkdir()
    line = one_line(CliRunner().invoke(app, [*base, "--encoder", str(tmp_path / "enc"), "--demos", str(demos)]))
    assert "enc" in line and "encoder" in line
    (demos / "hammer-v3.zarr" / "zarr.json").write_bytes(b"\xff\xfe damaged")
    line = one_line(CliRunner().invoke(app, [*base, "--encoder", str(tmp_path / "enc"), "--demos", str(demos),
                                             "--reference", "proprio"]))
    assert "hammer-v3.zarr is damaged" in line
    assert not (tmp_path / "policies").exists()
