"""Which precision a stage computes in: bfloat16 only where the hardware computes it natively.

Every ``bf16`` param (``encoder.bf16``, ``pretrain.bf16``, ``policy.bf16``, ``policy.embed_bf16``)
takes ``auto`` (the default), ``true`` or ``false``. ``auto`` is bfloat16 where the device has
native bfloat16 arithmetic and float32 elsewhere:

- CUDA: ``torch.cuda.is_bf16_supported()`` (Ampere and newer);
- CPU: AMX tiles or AVX-512 BF16, as torch reports them. Without either (AVX2-only CPUs: most
  laptops, AMD EPYC before Zen 4), torch emulates bfloat16 and a ViT-Ti step runs 5-20x slower
  than in float32 (measured in docs/experiments.md, section "Precision").

``true`` forces bfloat16 and ``false`` float32 on any device. The resolved choice is printed by
each stage (:func:`describe`) and recorded with its outputs (the encoders' ``source``, the
policies' config), so a result says which path made it.

    >>> resolve_bf16("auto", "cpu", native=False)
    False
    >>> resolve_bf16(True, "cpu", native=False)
    True
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import torch

from hrp_pipeline.config import TRUE_FALSE_AUTO

__all__ = ["AUTO", "announce", "check_bf16", "cpu_bf16_features", "describe", "native_bf16", "precision_name",
           "resolve_bf16"]

AUTO = "auto"


def check_bf16(value: bool | str, name: str = "bf16") -> None:
    """Raise ``ValueError`` unless ``value`` is ``True``, ``False`` or ``"auto"``."""
    TRUE_FALSE_AUTO(name, value)


@functools.cache
def cpu_bf16_features() -> tuple[str, ...]:
    """The CPU's native bfloat16 features torch can use: a subset of ``("AMX", "AVX512_BF16")``."""
    found = []
    cpu = getattr(torch, "cpu", None)
    # feature: (torch's probe, the /proc/cpuinfo flag used where torch has no probe)
    checks = {"AMX": ("_is_amx_tile_supported", "amx_bf16"), "AVX512_BF16": ("_is_avx512_bf16_supported", "avx512_bf16")}
    for feature, (fn, flag) in checks.items():
        probe = getattr(cpu, fn, None)
        if probe() if probe is not None else flag in _proc_cpu_flags():
            found.append(feature)
    return tuple(found)


def _proc_cpu_flags() -> set[str]:
    """The ``flags`` of /proc/cpuinfo (Linux), for a torch without the capability probes."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def native_bf16(device: torch.device | str) -> bool:
    """Whether ``device`` computes bfloat16 natively (see the module docstring)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        return bool(cpu_bf16_features())
    return False


def resolve_bf16(setting: bool | str, device: torch.device | str = "cpu", native: bool | None = None) -> bool:
    """The param ``setting`` (``True``, ``False`` or ``"auto"``) as a decision for ``device``;
    ``native`` overrides the hardware probe (for tests and for planning another machine's run)."""
    check_bf16(setting)
    if setting == AUTO:
        return native_bf16(device) if native is None else bool(native)
    return bool(setting)


def describe(bf16: bool, device: torch.device | str = "cpu") -> str:
    """One line for a stage's output: the precision and why, e.g. ``"float32 (cpu: no AMX or
    AVX512_BF16, torch's CPU capability AVX2)"``."""
    device = torch.device(device)
    if device.type == "cpu":
        features = cpu_bf16_features()
        has = f"native bfloat16: {', '.join(features)}" if features else "no AMX or AVX512_BF16"
        why = f"cpu: {has}, torch's CPU capability {torch.backends.cpu.get_cpu_capability()}"
    else:
        why = f"{device.type}: {'native' if native_bf16(device) else 'no native'} bfloat16"
    return f"{precision_name(bf16)} ({why})"


def announce(what: str, bf16: bool, device: torch.device | str = "cpu") -> str:
    """Print "``what`` in <precision> (<why>)" to stderr (once per run, before the work); returns the
    precision's name (``"bfloat16"`` or ``"float32"``) for the run's record."""
    print(f"{what} in {describe(bf16, device)}", file=sys.stderr, flush=True)
    return precision_name(bf16)


def precision_name(bf16: bool) -> str:
    """``"bfloat16"`` or ``"float32"``: how outputs record the precision that made them."""
    return "bfloat16" if bf16 else "float32"
