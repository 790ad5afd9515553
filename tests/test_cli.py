"""The installed `hrp-pipeline` console script exposes every stage dvc.yaml calls."""

import dataclasses
import shutil
import subprocess
import sys
import typing
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from stages.cli import app

from tests.conftest import REPO


def console_script(name: str = "hrp-pipeline") -> str:
    script = Path(sys.executable).with_name(name)
    assert script.exists(), f"the {name} console script is not installed in this environment"
    return str(script)


def test_console_script_lists_the_stages():
    out = subprocess.run([console_script(), "--help"], capture_output=True, text=True, check=True).stdout
    assert "ingest" in out and "show-clips" in out


def test_every_dvc_stage_command_is_a_cli_command():
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    # The installed console script itself (what dvc.yaml runs), once; each command's help in-process.
    result = subprocess.run([console_script(), "--help"], capture_output=True, text=True)
    assert result.returncode == 0 and "ingest" in result.stdout, result.stderr
    helps: dict[str, str] = {}
    for name, stage in stages.items():
        argv = stage["cmd"].split()
        assert argv[0] == "hrp-pipeline", f"stage {name} must call hrp-pipeline"
        if argv[1] not in helps:
            result = CliRunner().invoke(app, [argv[1], "--help"], terminal_width=200)
            assert result.exit_code == 0, result.output
            helps[argv[1]] = result.output
        for option in (a for a in argv[2:] if a.startswith("--")):
            assert option in helps[argv[1]], f"{name}: {option} is not an option of `hrp-pipeline {argv[1]}`"


def test_stage_params_in_dvc_yaml_match_what_the_stage_reads():
    from hrp_pipeline.detect.config import DetectConfig
    from hrp_pipeline.extract.config import ExtractConfig
    from hrp_pipeline.ingest.config import IngestConfig
    from hrp_pipeline.pretrain.config import EncoderConfig, PretrainConfig
    from hrp_pipeline.policy.train import PolicyConfig
    from hrp_pipeline.sim.config import SimConfig

    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    from hrp_pipeline.probe import ProbeConfig
    from hrp_pipeline.report import PARAMS as REPORT_PARAMS

    reads = {"ingest": IngestConfig.PARAMS, "detect": DetectConfig.PARAMS, "extract": ExtractConfig.PARAMS,
             "base_encoder": EncoderConfig.PARAMS, "pretrain": PretrainConfig.PARAMS, "demos": SimConfig.DEMOS_PARAMS,
             "train_policy": PolicyConfig.PARAMS, "train_reference": PolicyConfig.PARAMS,
             "evaluate": SimConfig.EVAL_PARAMS, "probe": ProbeConfig.PARAMS, "report": REPORT_PARAMS}
    assert set(stages) == set(reads), "every stage's params must be checked here"
    from hrp_pipeline.config import RUN_PARAMS

    for name, keys in reads.items():
        run = RUN_PARAMS if name != "report" else ()  # every compute stage also reads how it runs
        assert sorted(stages[name]["params"]) == sorted((*keys, *run)), name
    from hrp_pipeline.config import Params

    params = Params.load(REPO / "params.yaml")
    IngestConfig.from_params(params)  # the shipped params are valid
    DetectConfig.from_params(params)
    ExtractConfig.from_params(params)
    EncoderConfig.from_params(params)
    PretrainConfig.from_params(params)
    SimConfig.from_params(params)
    PolicyConfig.from_params(params)
    ProbeConfig.from_params(params)


def test_dvc_lock_records_only_stages_dvc_yaml_has():
    """`dvc repro` keeps the lock entries of stages that dvc.yaml no longer has (the 15 one-policy
    stages stayed after train_policy became one stage per encoder and seed): none may be committed."""
    listed = subprocess.run([console_script("dvc"), "stage", "list", "--name-only"], capture_output=True, text=True, check=True,
                            cwd=REPO).stdout.split()
    locked = yaml.safe_load((REPO / "dvc.lock").read_text())["stages"]
    assert listed and set(locked) == set(listed), sorted(set(locked) ^ set(listed))


def test_files_python_writes_beside_the_code_do_not_change_a_stage():
    """Byte-code caches are not code: without .dvcignore's lines, importing the package anywhere
    (on a machine without PYTHONDONTWRITEBYTECODE, i.e. most) made `dvc status` report every
    stage's code folders as modified."""
    written = ["hrp_pipeline/ingest/__pycache__/synthetic.cpython-311.pyc", "hrp_pipeline/vision/skin.pyc",
               "hrp_pipeline/ingest/.ruff_cache/0.1/123", "hrp_pipeline/.pytest_cache/v/cache/nodeids"]
    code = ["hrp_pipeline/worlds/synthetic.py", "stages/ingest.py"]
    check = subprocess.run([console_script("dvc"), "check-ignore", *written, *code], capture_output=True, text=True,
                           cwd=REPO)
    assert sorted(check.stdout.split()) == sorted(written), check.stdout + check.stderr


def _leaves(mapping: dict, prefix: str = "") -> list[str]:
    return [leaf for key, value in mapping.items()
            for leaf in (_leaves(value, f"{prefix}{key}.") if isinstance(value, dict) else [f"{prefix}{key}"])]


def _missing_fields(cls, section: dict, where: str, derived: set[str]) -> list[str]:
    """Fields of the config dataclass ``cls`` (recursively) that ``section`` of params.yaml lacks."""
    hints = typing.get_type_hints(cls)
    missing = []
    for f in dataclasses.fields(cls):
        name = f"{where}.{f.name}"
        if name in derived:
            continue
        if f.name not in section:
            missing.append(name)
        elif dataclasses.is_dataclass(hints[f.name]):
            missing += _missing_fields(hints[f.name], section[f.name], name, derived)
    return missing


def test_every_params_key_is_read_by_a_stage_and_every_option_is_in_params_yaml():
    """params.yaml is the documentation of every option: nothing in it is dead (each leaf is under
    a key some stage lists, and the stage's config accepts it: unknown keys are errors) and nothing
    a stage reads is missing from it."""
    from hrp_pipeline.config import Params
    from hrp_pipeline.detect.config import DetectConfig
    from hrp_pipeline.extract.config import ExtractConfig
    from hrp_pipeline.ingest.config import IngestConfig
    from hrp_pipeline.policy.train import PolicyConfig
    from hrp_pipeline.pretrain.config import EncoderConfig, PretrainConfig
    from hrp_pipeline.sim.config import SimConfig

    params = yaml.safe_load((REPO / "params.yaml").read_text())
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    listed = {key for name, stage in stages.items() if name != "report" for key in stage.get("params", [])}
    unread = [leaf for leaf in _leaves(params) if not any(leaf == k or leaf.startswith(f"{k}.") for k in listed)]
    assert not unread, f"params.yaml keys no stage reads: {unread}"
    # Filled in from top-level keys (future_offset, lambda_*, finetune_scheme) or derived.
    derived = {"ingest.future_offset", "ingest.synthetic.frame_size", "extract.future_offset", "pretrain.lambdas",
               "pretrain.finetune_scheme"}
    for section, cls in (("ingest", IngestConfig), ("detect", DetectConfig), ("extract", ExtractConfig),
                         ("encoder", EncoderConfig), ("pretrain", PretrainConfig), ("sim", SimConfig),
                         ("policy", PolicyConfig)):
        assert not _missing_fields(cls, params[section], section, derived), section
        cls.from_params(Params.of(params))  # and nothing in the section is unknown to it


def test_the_known_top_level_keys_are_params_yaml_s_and_a_typo_is_refused_with_its_match(tmp_path):
    from hrp_pipeline.config import TOP_LEVEL, ConfigError, Params

    params = yaml.safe_load((REPO / "params.yaml").read_text())
    assert sorted(TOP_LEVEL) == sorted(params)
    listed = {key.split(".")[0] for stage in yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"].values()
              for key in stage.get("params", [])}
    assert listed == set(TOP_LEVEL)
    params["lamda_hand"] = params.pop("lambda_hand")
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    with pytest.raises(ConfigError, match=r"unknown top-level key 'lamda_hand' \(did you mean 'lambda_hand'\?\)"):
        Params.load(tmp_path / "params.yaml")


@pytest.mark.parametrize("stage", ["ingest", "detect", "extract", "base-encoder", "pretrain", "demos", "train-policy",
                                   "evaluate", "probe", "report"])
def test_every_stage_refuses_an_unknown_top_level_key_in_one_line_before_work(stage, tmp_path):
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["seed"] = 1
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    required = ["--encoder", "models/base", "--out", str(tmp_path / "out")] if stage == "train-policy" else []
    result = CliRunner().invoke(app, [stage, "--params", str(tmp_path / "params.yaml"), *required])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "unknown top-level key 'seed' (did you mean 'seeds'?)" in lines[0], result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.yaml"]  # nothing written


def test_cross_stage_keys_are_defined_once_and_params_yaml_ships_their_defaults(tmp_path):
    from hrp_pipeline.config import FUTURE_OFFSET, PAPER_LAMBDAS, ConfigError, Params, TopLevel
    from hrp_pipeline.extract.config import ExtractConfig
    from hrp_pipeline.ingest.config import IngestConfig
    from hrp_pipeline.pretrain.config import PretrainConfig

    params = yaml.safe_load((REPO / "params.yaml").read_text())
    assert params["future_offset"] == FUTURE_OFFSET == IngestConfig().future_offset == ExtractConfig().future_offset
    assert {k: params[k] for k in PAPER_LAMBDAS} == PAPER_LAMBDAS
    # params.yaml ships every shared key at its one default
    assert Params.of(params).top == TopLevel() and Params.of({}).top == TopLevel()
    lambdas = PretrainConfig.from_params(Params.of(params)).lambdas
    assert (lambdas.ct, lambdas.hand, lambdas.obj) == tuple(PAPER_LAMBDAS.values())
    assert PretrainConfig.from_params(Params.of({**params, "lambda_hand": 0})).lambdas.hand == 0
    for cls, section in ((IngestConfig, "ingest"), (ExtractConfig, "extract")):
        assert cls.from_params(Params.of({**params, "future_offset": 12})).future_offset == 12
        with pytest.raises(ConfigError, match=f"{section}.future_offset: future_offset is a top-level key"):
            cls.from_params(Params.of({**params, section: {**params[section], "future_offset": 12}}))
        with pytest.raises(ConfigError, match="future_offset must be >= 1"):
            cls.from_params(Params.of({**params, "future_offset": 0}))
    for key, bad, message in (("seeds", [0, 0], "seeds must be a non-empty list of distinct"),
                              ("seeds", [True], r"seeds\[0\] must be an integer"),
                              ("threads", 0, "threads must be auto or a positive integer"),
                              ("finetune_scheme", "heads", "finetune_scheme must be one of layernorm, all"),
                              ("lambda_hand", "abc", "lambda_hand must be a number")):
        with pytest.raises(ConfigError, match=message):
            Params.of({**params, key: bad}, where="params.yaml")


def test_ci_runs_the_readme_test_command():
    assert "make test" in (REPO / ".ci" / "run").read_text()
    assert "make test" in (REPO / "README.md").read_text() and "make run" in (REPO / "README.md").read_text()
    assert shutil.which("make") is not None
