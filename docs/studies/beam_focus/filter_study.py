"""Filter variants on one world: decoder_conf paper + map Continuous/Reinit R@1.
usage: filter_study.py WORLD MODEL QSEED "k=v,k=v;default" FSEEDS [LEVEL]"""
import sys, time
import numpy as np
from mesh_mcl_ros.evaluation.methods import make_methods, predict_all
from mesh_mcl_ros.evaluation.mcl_runs import run_mode
from mesh_mcl_ros.baselines import make_source
from _setup import queries, variant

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
for v in variants:
    c = variant(v, qseed)
    out = []
    for fs in fseeds:
        t0 = time.time()
        cont = run_mode(method, preds, seqs, c, mb.sampler.sample, fs, None, progress=False,
                        mesh_map=mb.mesh_map)
        re = run_mode(method, preds, seqs, c, mb.sampler.sample, fs, c.eval.reinit_every,
                      progress=False, mesh_map=mb.mesh_map)
        out.append((r1(cont), r1(re)))
        print(f'  {v} fseed {fs}: map C {out[-1][0]:.3f} R {out[-1][1]:.3f} '
              f'({time.time()-t0:.0f}s)', flush=True)
    a = np.array(out)
    print(f'{v}: map C {a[:,0].mean():.3f} R {a[:,1].mean():.3f}', flush=True)
