"""bf16: auto | true | false: the decision from a given capability, the params check, and the
hardware probe against the CPU's own flags."""

from pathlib import Path

import pytest

from hrp_pipeline.config import ConfigError, Params
from hrp_pipeline.policy.train import PolicyConfig
from hrp_pipeline.precision import (check_bf16, cpu_bf16_features, describe, native_bf16, precision_name,
                                    resolve_bf16)
from hrp_pipeline.pretrain.config import EncoderConfig, PretrainConfig


@pytest.mark.parametrize(("setting", "native", "expected"), [
    ("auto", True, True),     # AMX / AVX512-BF16 / CUDA: bfloat16
    ("auto", False, False),   # AVX2 only: float32
    (True, False, True),      # forced on, whatever the hardware
    (False, True, False),     # forced off
])
def test_precision_from_a_given_capability(setting, native, expected):
    assert resolve_bf16(setting, "cpu", native=native) is expected


def test_auto_follows_the_hardware_probe():
    assert resolve_bf16("auto", "cpu") is native_bf16("cpu") is bool(cpu_bf16_features())


def test_the_probe_agrees_with_the_cpu_flags():
    """On Linux, torch's AMX / AVX512-BF16 probes say what /proc/cpuinfo's flags say (an AVX2-only
    CPU, such as the project's AMD EPYC machines, has neither and gets float32)."""
    cpuinfo = Path("/proc/cpuinfo")
    if not cpuinfo.exists():
        pytest.skip("no /proc/cpuinfo")
    flags = set()
    for line in cpuinfo.read_text().splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            break
    features = set(cpu_bf16_features())
    assert ("AVX512_BF16" in features) == ("avx512_bf16" in flags)
    assert ("AMX" in features) == ({"amx_bf16", "amx_tile"} <= flags)


def test_describe_names_the_precision_and_the_reason():
    line = describe(False, "cpu")
    assert line.startswith("float32 (cpu: ") and "capability" in line
    assert describe(True, "cpu").startswith("bfloat16")
    assert precision_name(True) == "bfloat16" and precision_name(False) == "float32"


@pytest.mark.parametrize("bad", ["yes", "bf16", 1, 0.5, None])
def test_anything_but_true_false_auto_is_refused(bad):
    with pytest.raises(ValueError, match="true, false or auto"):
        check_bf16(bad)


@pytest.mark.parametrize("value", ["auto", True, False])
def test_every_bf16_param_takes_auto_true_false(value):
    assert EncoderConfig.from_params(Params.of({"encoder": {"bf16": value}})).bf16 == value
    assert PretrainConfig.from_params(Params.of({"pretrain": {"bf16": value}})).bf16 == value
    config = PolicyConfig.from_params(Params.of({"policy": {"bf16": value, "embed_bf16": value}}))
    assert config.bf16 == value and config.embed_bf16 == value


def test_the_defaults_are_auto():
    assert EncoderConfig().bf16 == PretrainConfig().bf16 == PolicyConfig().bf16 == PolicyConfig().embed_bf16 == "auto"


@pytest.mark.parametrize(("value", "message"), [("fast", "true, false or auto"), (1, "bool or str")])
def test_a_bad_bf16_param_names_its_key(value, message):
    with pytest.raises(ConfigError, match=message) as err:
        PolicyConfig.from_params(Params.of({"policy": {"embed_bf16": value}}))
    assert "embed_bf16" in str(err.value)
