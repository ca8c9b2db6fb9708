"""TorchScript export: one self-describing model file (DESIGN.md, "Contracts").

The file is ``torch.jit.script`` of the network (``forward(points)`` with pure-torch grouping,
``forward_grouped(points, fps_idx, ball_idx)`` with precomputed indices) saved with
``torch.jit.save``; its metadata travels inside the same zip archive as the extra file
:data:`METADATA_NAME` (JSON): mesh fingerprint, navigable volume V, coordinate normalisation,
K, head, the whole resolved config (sensor, preprocessing, model, ...), config schema version
and package version. Nothing is pickled: loading uses ``torch.jit.load`` only.

The exported network is an eval-mode copy whose BatchNorm layers are folded into the
preceding linear layers (:func:`fold_batchnorm`), which saves a pass over every activation.
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
import warnings

import torch
from torch import nn

from mesh_mcl_ros import __version__
from mesh_mcl_ros.config import Config, SCHEMA_VERSION
from mesh_mcl_ros.errors import ModelFileError

#: ``metadata['format']`` of every exported model.
FORMAT = 'mesh_mcl_ros.observation_model'
#: Bumped when the metadata layout or the scripted interface changes.
FORMAT_VERSION = 1
#: Name of the JSON metadata inside the TorchScript archive.
METADATA_NAME = 'mesh_mcl_ros.json'


def build_metadata(cfg: Config, mesh_fingerprint: str, volume_m3: float,
                   center: list[float], scale: float, training: dict | None = None,
                   wall_histogram=None) -> dict:
    """The metadata contract of an exported model.

    Args:
        cfg: the resolved config the model was trained with.
        mesh_fingerprint: sha256 of the training mesh (``MeshMap.fingerprint``).
        volume_m3: navigable volume V, m^3.
        center: ``(3,)`` normalisation centre, metres, map frame.
        scale: normalisation scale, metres.
        training: optional summary (epochs, steps, validation recall).
        wall_histogram: ``(180,)`` wall-direction histogram of the training mesh
            (``walls``): what the run-time heading search of a heading-canonical model
            (``heading.mode`` walls / uniform) correlates scans with. A file without the
            ``heading`` entry is a sensor-frame model (the paper's, mode ``off``).
    """
    return {
        'format': FORMAT,
        'format_version': FORMAT_VERSION,
        'package_version': __version__,
        'schema_version': SCHEMA_VERSION,
        'mesh_fingerprint': str(mesh_fingerprint),
        'volume_m3': float(volume_m3),
        'normalization': {'center': [float(c) for c in center], 'scale': float(scale)},
        'num_hypotheses': (int(cfg.model.diffusion_samples) if cfg.model.head == 'diffusion'
                           else int(cfg.model.num_hypotheses)),
        'head': cfg.model.head,
        'confidence': bool(cfg.model.confidence) and cfg.model.head == 'decoder',
        'config': cfg.to_dict(),
        'training': training or {},
        'heading': {'mode': cfg.heading.mode,
                    'wall_histogram': (None if wall_histogram is None
                                       else [float(v) for v in wall_histogram])},
    }


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """An eval-mode deep copy of ``model`` with every ``ChannelBatchNorm`` folded into the
    linear layer(s) feeding it (the same function up to float rounding)."""
    from mesh_mcl_ros.model.pointnet2 import SetAbstraction, SharedMLP

    out = copy.deepcopy(model).eval()
    for module in out.modules():
        if isinstance(module, SharedMLP):
            for i, (linear, norm) in enumerate(zip(module.linears, module.norms)):
                module.linears[i] = _fold([linear], norm.bn)[0]
                module.norms[i] = nn.Identity()
        elif isinstance(module, SetAbstraction):
            lins = [module.xyz_proj] + ([module.feat_proj] if module.feat_proj is not None
                                        else [])
            folded = _fold(lins, module.norm0.bn)
            module.xyz_proj = folded[0]
            if module.feat_proj is not None:
                module.feat_proj = folded[1]
            module.norm0 = nn.Identity()
    return out


def _fold(linears: list[nn.Linear], bn: nn.BatchNorm1d) -> list[nn.Linear]:
    """``bn(sum_i linear_i(x_i))`` as new linears; the bias goes to the first one."""
    with torch.no_grad():
        gamma = bn.weight if bn.affine else torch.ones_like(bn.running_var)
        beta = bn.bias if bn.affine else torch.zeros_like(bn.running_mean)
        s = gamma / torch.sqrt(bn.running_var + bn.eps)
        out = []
        for i, lin in enumerate(linears):
            new = nn.Linear(lin.in_features, lin.out_features, bias=(i == 0))
            new.weight.copy_(lin.weight * s[:, None])
            b = lin.bias if lin.bias is not None else torch.zeros_like(s)
            if i == 0:
                new.bias.copy_(b * s + beta - bn.running_mean * s)
            out.append(new)
    return out


def script_model(model: nn.Module) -> torch.jit.ScriptModule:
    """``torch.jit.script`` of an eval-mode model (TorchScript's deprecation warning muted)."""
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', FutureWarning)
        return torch.jit.script(model.eval())


def export_model(model: nn.Module, path: str | Path, metadata: dict) -> Path:
    """Fold, script and save ``model`` with ``metadata`` to ``path`` (atomically).

    Returns:
        The written path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scripted = script_model(fold_batchnorm(model))
    tmp = path.with_name(path.name + '.tmp')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', FutureWarning)
        torch.jit.save(scripted, str(tmp),
                       _extra_files={METADATA_NAME: json.dumps(metadata, sort_keys=True)})
    os.replace(tmp, path)
    return path


def load_exported(path: str | Path, device: str | torch.device = 'cpu'
                  ) -> tuple[torch.jit.ScriptModule, dict]:
    """``(scripted module, metadata)`` of an exported model file.

    Raises:
        ModelFileError: missing file, not a TorchScript archive, or no / foreign metadata.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f'model file {path} does not exist; train one with '
                             '"mesh-mcl train" or export a checkpoint with "mesh-mcl export"')
    extra = {METADATA_NAME: ''}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', FutureWarning)
            module = torch.jit.load(str(path), map_location=device, _extra_files=extra)
    except Exception as exc:  # torch raises RuntimeError / ValueError for foreign files
        raise ModelFileError(f'{path} is not a TorchScript model file ({exc.__class__.__name__}:'
                             f' {str(exc).splitlines()[0] if str(exc) else ""}); export one '
                             'with "mesh-mcl export"') from None
    try:
        meta = json.loads(extra[METADATA_NAME] or 'null')
    except (ValueError, UnicodeDecodeError):
        meta = None
    if not isinstance(meta, dict) or meta.get('format') != FORMAT:
        raise ModelFileError(f'{path} is a TorchScript file but not a mesh_mcl_ros observation '
                             'model (no metadata); export one with "mesh-mcl export"')
    if meta.get('format_version') != FORMAT_VERSION:
        raise ModelFileError(f'{path} has model format version {meta.get("format_version")}, '
                             f'this build reads {FORMAT_VERSION}; re-export it with this '
                             'version of mesh-mcl')
    return module, meta
