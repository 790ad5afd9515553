"""The installed `hrp-pipeline` console script exposes every stage dvc.yaml calls."""

import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from tests.conftest import REPO


def console_script() -> str:
    script = Path(sys.executable).with_name("hrp-pipeline")
    assert script.exists(), "the hrp-pipeline console script is not installed in this environment"
    return str(script)


def test_console_script_lists_the_stages():
    out = subprocess.run([console_script(), "--help"], capture_output=True, text=True, check=True).stdout
    assert "ingest" in out and "show-clips" in out


def test_every_dvc_stage_command_is_a_cli_command():
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    for name, stage in stages.items():
        argv = stage["cmd"].split()
        assert argv[0] == "hrp-pipeline", f"stage {name} must call hrp-pipeline"
        result = subprocess.run([console_script(), argv[1], "--help"], capture_output=True, text=True)
        assert result.returncode == 0, result.stderr
        for option in (a for a in argv[2:] if a.startswith("--")):
            assert option in result.stdout, f"{name}: {option} is not an option of `hrp-pipeline {argv[1]}`"


def test_stage_params_in_dvc_yaml_match_what_the_stage_reads():
    from hrp_pipeline.detect.config import DetectConfig
    from hrp_pipeline.extract.config import ExtractConfig
    from hrp_pipeline.ingest.config import IngestConfig
    from hrp_pipeline.pretrain.config import EncoderConfig, PretrainConfig
    from hrp_pipeline.policy.train import PolicyConfig
    from hrp_pipeline.sim.config import SimConfig

    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    reads = {"ingest": IngestConfig.PARAMS, "detect": DetectConfig.PARAMS, "extract": ExtractConfig.PARAMS,
             "base_encoder": EncoderConfig.PARAMS, "pretrain": PretrainConfig.PARAMS, "demos": SimConfig.DEMOS_PARAMS,
             "train_policy": PolicyConfig.PARAMS, "evaluate": SimConfig.EVAL_PARAMS}
    assert set(stages) == set(reads), "every stage's params must be checked here"
    for name, keys in reads.items():
        assert sorted(stages[name]["params"]) == sorted(keys), name
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    IngestConfig.from_params(params)  # the shipped params are valid
    DetectConfig.from_params(params)
    ExtractConfig.from_params(params)
    EncoderConfig.from_params(params)
    PretrainConfig.from_params(params)
    SimConfig.from_params(params)
    PolicyConfig.from_params(params)


def test_ci_runs_the_readme_test_command():
    assert "make test" in (REPO / ".ci" / "run").read_text()
    assert "make test" in (REPO / "README.md").read_text() and "make run" in (REPO / "README.md").read_text()
    assert shutil.which("make") is not None
