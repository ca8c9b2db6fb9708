"""Per real query scan (every 6th step), clouds of 100 particles around the true pose on every
storey (same height above the floor, NOISE m / 3 deg): the true storey's log-likelihood lead
over the best wrong one, focus off / on.
usage: storey_gap.py WORLD QSEED [NOISE]"""
import sys
import numpy as np
from scipy.special import logsumexp
from mesh_mcl_ros.evaluation.sequences import storeys, storey_of
from _setup import queries
from mesh_mcl_ros.filter.map_likelihood import BeamLikelihood
from mesh_mcl_ros.geometry import quat_from_yaw, yaw_of
import dataclasses

world, qseed = sys.argv[1], int(sys.argv[2])
noise = float(sys.argv[3]) if len(sys.argv) > 3 else 0.3
cfg, mb, seqs = queries(world, qseed)
floors = storeys(mb); h = cfg.poses.height_mean_m
rng = np.random.default_rng(0)
N = 100
res = {k: [] for k in ('off', 'on')}
for seq in seqs:
    for t in range(0, len(seq), 6):
        p = seq.truth[t]
        own_i = storey_of(p[None, :3], floors, h)[0]
        parts = []
        for f in floors:
            c = np.repeat(p[None], N, axis=0)
            c[:, 2] += f - floors[own_i]
            c[:, :2] += rng.normal(0, noise, (N, 2))
            yaw = yaw_of(p[None, 3:])[0] + rng.normal(0, np.radians(3), N)
            c[:, 3:] = quat_from_yaw(yaw)
            parts.append(c)
        cloud = np.concatenate(parts)
        for k, fc in (('off', dataclasses.replace(cfg.filter, map_focus_beams=0)),
                      ('on', dataclasses.replace(cfg.filter, map_focus_beams=64))):
            lik = BeamLikelihood(mb.mesh_map, fc, np.random.default_rng(t))
            ll = lik.log_likelihood(cloud, seq.scans[t], log_prior=np.zeros(len(cloud)))
            per = np.array([logsumexp(ll[i*N:(i+1)*N]) for i in range(len(floors))])
            gap = per[own_i] - np.max(np.delete(per, own_i))
            res[k].append(gap)
for k, g in res.items():
    g = np.array(g)
    print(f'{k}: n {len(g)} median gap {np.median(g):.2f} mean {g.mean():.2f} '
          f'wrong-storey-wins {np.mean(g < 0):.3f}')
