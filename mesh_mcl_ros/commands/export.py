"""``mesh-mcl export --checkpoint CKPT --out FILE``: TorchScript model file from a checkpoint."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('export', help='export a training checkpoint as a TorchScript model')
    p.add_argument('--checkpoint', required=True,
                   help='checkpoint.pt of a training folder, or the folder')
    p.add_argument('--out', required=True, metavar='FILE',
                   help='model file to write (.pt; a folder: FOLDER/model.pt)')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mesh_mcl_ros.train import export_checkpoint

    from mesh_mcl_ros.train import CHECKPOINT_NAME, MODEL_NAME

    checkpoint, out = Path(args.checkpoint), Path(args.out)
    if checkpoint.is_dir():            # a training folder
        checkpoint = checkpoint / CHECKPOINT_NAME
    if out.is_dir():
        out = out / MODEL_NAME
    path = export_checkpoint(checkpoint, out)
    log.info('model written to %s', path)
    return 0
