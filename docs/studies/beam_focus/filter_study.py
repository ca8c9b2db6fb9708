"""Filter variants on one world: decoder_conf paper + map Continuous/Reinit R@1.
usage: filter_study.py WORLD MODEL QSEED "k=v,k=v;default" FSEEDS [LEVEL]"""
import sys
import numpy as np
from mesh_mcl_ros.evaluation.methods import make_methods, predict_all
from mesh_mcl_ros.baselines import make_source
from _setup import queries, runs

world, model, qseed = sys.argv[1], sys.argv[2], int(sys.argv[3])
variants = [v.strip() for v in sys.argv[4].split(';')]
fseeds = [int(s) for s in sys.argv[5].split(',')]
level = sys.argv[6] if len(sys.argv) > 6 else 'light'
cfg, mb, seqs = queries(world, qseed, level)
src = make_source('decoder_conf', cfg, mb, model_path=model)
method = make_methods({'decoder_conf': src})[0]
preds = predict_all(method, seqs, False)
def r1(run):
    return float(np.mean(run.all_errors() < 1.0))
out = {}
for v, fs, c, cont, re, sec in runs(method, preds, seqs, mb, variants, qseed, fseeds, True):
    out.setdefault(v, []).append((r1(cont), r1(re)))
    print(f'  {v} fseed {fs}: map C {out[v][-1][0]:.3f} R {out[v][-1][1]:.3f} ({sec:.0f}s)',
          flush=True)
    if fs == fseeds[-1]:
        a = np.array(out[v])
        print(f'{v}: map C {a[:,0].mean():.3f} R {a[:,1].mean():.3f}', flush=True)
