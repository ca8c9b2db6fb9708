"""Map mode's storey choice in a world, without a trained model: every scan's MoG knows
x, y (truth + N(0, XY_SIGMA)) and the heading but puts equal weight on every storey.
usage: storey_oracle.py WORLD QSEED "variant;variant" FSEEDS [LEVEL]
With STRIPS=1 in the environment, every run also prints its walks step by step ('.' right
storey and within 1 m, 'S' wrong storey, 'X' right storey but more than 1 m off).
With SURE=W (0 < W < 1) the MoG is sure of one storey instead: every 10 steps it picks the
right storey with probability 1/2, else a wrong one, and puts weight W on it (the rest spread
evenly) -- a stand-in for a model that decides the storey, right about half the time."""
import os, sys
import numpy as np
from mesh_mcl_ros.evaluation.methods import Method, Predictions
from mesh_mcl_ros.evaluation.sequences import storeys, storey_of
from _setup import queries, runs
from mesh_mcl_ros.model.mog import MoG
from mesh_mcl_ros.geometry import yaw_of

world, qseed = sys.argv[1], int(sys.argv[2])
variants = [v.strip() for v in sys.argv[3].split(';')]
fseeds = [int(s) for s in sys.argv[4].split(',')]
level = sys.argv[5] if len(sys.argv) > 5 else 'light'
XY_SIGMA = 0.5
cfg, mb, seqs = queries(world, qseed, level)
floors = storeys(mb)
h = cfg.poses.height_mean_m
rng = np.random.default_rng(0)
SURE = float(os.environ.get('SURE', 0))
mogs = []
for seq in seqs:
    ms = []
    for t in range(len(seq)):
        p = seq.truth[t]
        k = storey_of(p[None, :3], floors, h)[0]
        own = floors[k]
        if SURE and t % 10 == 0:
            pick = k if rng.random() < 0.5 else rng.choice(
                [j for j in range(len(floors)) if j != k])
        weights = np.full(len(floors), 1 / len(floors))
        if SURE:
            weights = np.full(len(floors), (1 - SURE) / (len(floors) - 1))
            weights[pick] = SURE
        xy = p[:2] + rng.normal(0, XY_SIGMA, 2)
        means = np.array([[xy[0], xy[1], p[2] - own + f] for f in floors])
        yaw = float(yaw_of(p[None, 3:])[0]) + rng.normal(0, np.radians(5))
        ms.append(MoG(means, np.tile([XY_SIGMA, 0.2], (len(floors), 1)),
                      weights, beta=0.8,
                      yaws=np.full(len(floors), yaw), yaw_sigma=0.2))
    mogs.append(ms)
preds = Predictions(mogs, [s.truth[:, :3] for s in seqs])
method = Method('decoder_conf', None, True)
print(f'{world}: {len(floors)} storeys, {len(seqs)} walks', flush=True)
out = {}
for v, fs, c, cont, _, sec in runs(method, preds, seqs, mb, variants, qseed, fseeds):
    e = cont.all_errors()
    est, tru = cont.all_positions()
    right = float(np.mean(storey_of(est, floors, h) == storey_of(tru, floors, h)))
    out.setdefault(v, []).append((float(np.mean(e < 1.0)), right))
    if os.environ.get('STRIPS'):
        for w, (ew, pw, tw) in enumerate(zip(cont.errors, cont.estimates, cont.truths)):
            ok = storey_of(pw, floors, h) == storey_of(tw, floors, h)
            print(f'    walk {w} ' + ''.join('S' if not o else ('.' if x < 1.0 else 'X')
                                             for o, x in zip(ok, ew)), flush=True)
    print(f'  {v} fseed {fs}: map C R@1 {out[v][-1][0]:.3f} right storey {right:.3f} '
          f'({sec:.0f}s)', flush=True)
    if fs == fseeds[-1]:
        a = np.array(out[v])
        print(f'{v}: map C {a[:,0].mean():.3f} storey {a[:,1].mean():.3f}', flush=True)
