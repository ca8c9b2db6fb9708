"""Seeding the particle filter from one scan's global search (``mesh_mcl_ros.locate``):
map-mode MCL Continuous / Reinit Recall@1 m on the evaluation walks, three ways on the same
queries and filter seeds --

* ``model``: the trained model's MoG weighs and injects, the filter starts uniform (the
  shipped map mode);
* ``model+seed``: the same, every (re-)initialisation seeded by ``locate`` on that step's scan
  (``ParticleFilter.seed`` of ``locate.seed_poses``);
* ``model+model-seed``: as ``model+seed``, the search round the model's MoG
  (``locate.seed_filter=model``);
* ``seed only``: no model at all -- seeded by ``locate``, weighed by the map likelihood alone,
  nothing injected (``ParticleFilter.step`` with ``mog=None``).

Every seeded variant searches again after ``locate.seed_retry_updates`` steps in a row
without a converged estimate (``evaluation.mcl_runs.run_mode``, as the localizer does).

usage: seed_study.py WORLD MODEL|none QSEED FSEEDS [LEVEL] [VARIANTS] [OVERRIDES]
VARIANTS: comma-separated names above (default, or empty: all that the MODEL argument
allows); OVERRIDES: comma-separated config settings (``locate.seed_retry_updates=10``).
QSEED 1 and FSEEDS 1 are the queries and filter draws of ``mesh-mcl evaluate --seed 1``.
Run from the repository root with the venv's python. Each scan is located once (the search
does not depend on the filter seed) and the result reused by every variant."""
from pathlib import Path
import pickle
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'beam_focus'))
from _setup import queries  # noqa: E402

from mesh_mcl_ros.baselines import make_source  # noqa: E402
from mesh_mcl_ros.evaluation.methods import Method, Predictions, predict_all  # noqa: E402
from mesh_mcl_ros.evaluation.mcl_runs import run_mode  # noqa: E402
from mesh_mcl_ros.locate import locate, seed_poses  # noqa: E402

world, model, qseed = sys.argv[1], sys.argv[2], int(sys.argv[3])
fseeds = [int(s) for s in sys.argv[4].split(',')]
level = sys.argv[5] if len(sys.argv) > 5 else 'light'
wanted = sys.argv[6].split(',') if len(sys.argv) > 6 and sys.argv[6] else None
overrides = sys.argv[7].split(',') if len(sys.argv) > 7 else []
cfg, mb, seqs = queries(world, qseed, level)
cfg.override(overrides)

# located scans, kept between runs (the search does not depend on the filter or variant)
CACHE = Path.home() / 'runs' / f'locate_results_{world}_{qseed}_{level}.pkl'
cache = pickle.loads(CACHE.read_bytes()) if CACHE.exists() else {}
found, seconds, counted = {}, {}, set()


def seeder_for(model=None):
    kind = 'map' if model is None else 'model'

    def seeder(points):
        key = (kind, points.tobytes()[:64], float(points.sum()))
        if key not in cache:
            t0 = time.time()
            res = locate(points, mb.mesh_map, cfg, model=model, seed=0)
            truth = seq_truth[key[1:]]
            cache[key] = (res, time.time() - t0,
                          float(np.linalg.norm(res.best.pose[:3] - truth[:3])))
            CACHE.parent.mkdir(parents=True, exist_ok=True)
            CACHE.write_bytes(pickle.dumps(cache))
        res, sec, err = cache[key]
        seed = seed_poses(res, cfg)
        if key not in counted:
            counted.add(key)
            seconds.setdefault(kind, []).append(sec)
            found.setdefault(kind, []).append(err)
        return seed
    return seeder


# the truth of every scan, to report how often the single-scan search is right
seq_truth = {}
for seq in seqs:
    for t in range(len(seq)):
        p = seq.scans[t]
        seq_truth[(p.tobytes()[:64], float(p.sum()))] = seq.truth[t]
seeder = seeder_for()


def r1(run):
    return float(np.mean(run.all_errors() < 1.0))


variants = []
if model != 'none':
    src = make_source('decoder_conf', cfg, mb, model_path=model)
    plain = Method('decoder_conf', src, True)
    preds = predict_all(plain, seqs, False)
    variants += [('model', plain, preds),
                 ('model+seed', Method('decoder_conf', src, True, seeder), preds),
                 ('model+model-seed', Method('decoder_conf', src, True, seeder_for(src)),
                  preds)]
none_preds = Predictions([[None] * len(s) for s in seqs], [np.zeros((len(s), 3)) for s in seqs])
variants.append(('seed only', Method('locate', None, False, seeder), none_preds))
variants = [v for v in variants if wanted is None or v[0] in wanted]

for name, method, preds in variants:
    rows = []
    for fs in fseeds:
        t0 = time.time()
        cont = run_mode(method, preds, seqs, cfg, mb.sampler.sample, fs, None,
                        progress=False, mesh_map=mb.mesh_map)
        re = run_mode(method, preds, seqs, cfg, mb.sampler.sample, fs, cfg.eval.reinit_every,
                      progress=False, mesh_map=mb.mesh_map)
        rows.append((r1(cont), r1(re)))
        first = [int(np.argmax(e < 1.0)) + 1 if np.any(e < 1.0) else None for e in cont.errors]
        print(f'  {name} fseed {fs}: map C {rows[-1][0]:.3f} R {rows[-1][1]:.3f} '
              f'first fix (step) {first} ({time.time() - t0:.0f}s)', flush=True)
    a = np.array(rows)
    print(f'{name}: map C {a[:, 0].mean():.3f} R {a[:, 1].mean():.3f}', flush=True)
for kind, errors in found.items():
    f = np.array(errors)
    print(f'locate ({kind}): {len(f)} scans, best hypothesis within 1 m {np.mean(f < 1.0):.3f}, '
          f'within 0.25 m {np.mean(f < 0.25):.3f}, median {np.median(seconds[kind]):.1f} s a '
          'scan', flush=True)
