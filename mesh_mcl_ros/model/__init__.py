"""The learned observation model: PointNet++ encoder, transformer MoG decoder (or diffusion
head), losses, TorchScript export and the run-time :class:`ObservationModel`.

``MoG`` is numpy-only; the torch parts are imported on first use, so that
``from mesh_mcl_ros.model import MoG`` stays light (the particle filter needs only that).
"""

from __future__ import annotations

import importlib
from typing import Any

from mesh_mcl_ros.model.mog import MoG

_LAZY = {
    'build_model': 'mesh_mcl_ros.model.network',
    'count_parameters': 'mesh_mcl_ros.model.network',
    'DecoderNetwork': 'mesh_mcl_ros.model.network',
    'DiffusionNetwork': 'mesh_mcl_ros.model.network',
    'ObservationModel': 'mesh_mcl_ros.model.observation',
    'export_model': 'mesh_mcl_ros.model.export',
    'build_metadata': 'mesh_mcl_ros.model.export',
    'load_exported': 'mesh_mcl_ros.model.export',
}

__all__ = ['MoG', *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
