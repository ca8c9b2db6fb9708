"""Numeric precision: where bf16 autocast is worth it, and the autocast context itself."""

from __future__ import annotations

import contextlib
from functools import lru_cache
from pathlib import Path

import torch

from mesh_mcl_ros.errors import ConfigError

#: /proc/cpuinfo flags of CPUs with native bf16 matrix instructions (AMX, AVX512-BF16).
BF16_CPU_FLAGS = ('amx_bf16', 'avx512_bf16')
#: Accepted precision names (``model.inference_precision``, ``train.precision``).
PRECISIONS = ('auto', 'bf16', 'fp32')


@lru_cache(maxsize=1)
def cpu_has_bf16() -> bool:
    """True when this CPU advertises AMX-BF16 or AVX512-BF16 (Linux ``/proc/cpuinfo``)."""
    try:
        flags = Path('/proc/cpuinfo').read_text()
    except OSError:
        return False
    return any(f in flags.split() for f in BF16_CPU_FLAGS)


def resolve_precision(name: str, device: torch.device) -> str:
    """``auto`` -> ``bf16`` on bf16-capable CPUs / GPUs, else ``fp32``; checks the name."""
    if name not in PRECISIONS:
        raise ConfigError(f'precision must be one of {PRECISIONS}, got "{name}"')
    if name != 'auto':
        return name
    if device.type == 'cuda':
        return 'bf16' if torch.cuda.is_bf16_supported() else 'fp32'
    return 'bf16' if cpu_has_bf16() else 'fp32'


def autocast(precision: str, device: torch.device) -> contextlib.AbstractContextManager:
    """``torch.autocast`` to bf16 for ``precision == 'bf16'``, a no-op context otherwise."""
    if precision == 'bf16':
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()
