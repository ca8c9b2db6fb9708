"""What every script of this study starts from: the map, the query walks of an evaluation
seed (the same as ``mesh-mcl evaluate --seed QSEED``), and a config per variant."""
import numpy as np

from mesh_mcl_ros.commands.evaluate import SEQUENCE_STREAM
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.evaluation import make_query_sequences
from mesh_mcl_ros.mesh import Building
from mesh_mcl_ros.worlds import as_built, build_world


def queries(world: str, qseed: int, level: str = 'light'):
    """(config, map Building, query sequences) of ``world`` for evaluation seed ``qseed``."""
    cfg = variant('default', qseed)
    mesh = build_world(world)
    mb = Building.from_mesh(mesh, cfg)
    qb = Building.from_mesh(as_built(mesh, level, qseed), cfg)
    seqs = make_query_sequences(qb, cfg, np.random.default_rng([qseed, SEQUENCE_STREAM]),
                                progress=False)
    return cfg, mb, seqs


def variant(v: str, qseed: int) -> Config:
    """The config of a variant: 'default' or 'section.key=value,section.key=value'."""
    c = Config()
    c.set('eval.seed', qseed)
    return c if v == 'default' else c.override(v.split(','))


def runs(method, preds, seqs, mb, variants, qseed: int, fseeds, reinit: bool = False):
    """For every variant and filter seed: (variant, seed, config, map-mode Continuous run,
    Reinit run or None, seconds), in order -- the loop every study script runs."""
    import time
    from mesh_mcl_ros.evaluation.mcl_runs import run_mode
    for v in variants:
        c = variant(v, qseed)
        for fs in fseeds:
            t0 = time.time()
            cont = run_mode(method, preds, seqs, c, mb.sampler.sample, fs, None,
                            progress=False, mesh_map=mb.mesh_map)
            re = run_mode(method, preds, seqs, c, mb.sampler.sample, fs, c.eval.reinit_every,
                          progress=False, mesh_map=mb.mesh_map) if reinit else None
            yield v, fs, c, cont, re, time.time() - t0
