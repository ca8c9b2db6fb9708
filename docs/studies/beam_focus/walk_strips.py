"""Where a map-mode run goes wrong, walk by walk: '.' within 1 m, 'S' wrong storey, 'X' right
storey but more than 1 m off.
usage: walk_strips.py WORLD MODEL QSEED FSEED "variant;variant"   (light as-built)"""
import sys, numpy as np
from mesh_mcl_ros.evaluation.methods import make_methods, predict_all
from mesh_mcl_ros.evaluation.mcl_runs import run_mode
from mesh_mcl_ros.evaluation.sequences import storeys, storey_of
from mesh_mcl_ros.baselines import make_source
from _setup import queries, variant
world, model, qseed, fs = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
variants = sys.argv[5].split(';')
cfg, mb, seqs = queries(world, qseed)
method = make_methods({'decoder_conf': make_source('decoder_conf', cfg, mb, model_path=model)})[0]
preds = predict_all(method, seqs, False)
floors = storeys(mb); h = cfg.poses.height_mean_m
for v in variants:
    c = variant(v, qseed)
    run = run_mode(method, preds, seqs, c, mb.sampler.sample, fs, None, progress=False, mesh_map=mb.mesh_map)
    est, tru = run.all_positions()
    wrong = storey_of(est, floors, h) != storey_of(tru, floors, h)
    hor = np.linalg.norm(est[:, :2] - tru[:, :2], axis=1)
    print(v, f'R@1 {np.mean(run.all_errors()<1):.3f} wrong storey {wrong.mean():.3f} '
          f'right storey but xy>1m {np.mean(~wrong & (hor>1)):.3f}')
    for s, e in enumerate(run.errors):
        print('   walk', s, ''.join('.' if x < 1 else ('S' if w else 'X') for x, w in zip(e, wrong[sum(len(q) for q in run.errors[:s]):][:len(e)])))
