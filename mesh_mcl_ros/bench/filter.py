"""``filter`` benchmark group: the MCL step without the model, and a ScanContext query.

* ``filter_step_ms_p50``: median wall time of ``ParticleFilter.step`` (motion, Eq. 4 weights
  including the MoG log-likelihood, systematic resampling, injection, DBSCAN estimate) with
  N = 1000 over global-localization runs in the ``site`` world (3 storeys, 9100 m^3):
  particles start from the pose sampler; the synthetic MoG has a mode at the truth in 60 % of
  the scans, a twin mode one storey away in all, and random decoys (so the runs cover the
  spread-out, multi-modal and converged phases); the MoGs are
  made beforehand (the model is not timed). The filter is re-initialised every 10 steps
  (*Reinit*); ``_first`` / ``_tracking``: the steps right after an initialisation / the rest.
* ``*_cpu_ms_p50``: the same steps in process CPU time (what the step costs when the shared
  cores are busy with other work: wall time then includes waiting for a core).
* ``filter_step_ms_p50_n100k``: the same with N = 100,000 (``filter.dbscan_min_samples`` kept
  at its configured 100).
* ``filter_part_*_ms_p50``: the parts of the N = 1000 step; ``dbscan_sklearn_ms_p50`` vs
  ``dbscan_grid_ms_p50`` on the same converged particle set, side by side.
* ``map_likelihood_ms_p50``: the beam likelihood of map mode (``filter.map_likelihood``:
  ``filter.map_beams`` beams of a simulated scan cast from N = 1000 particles, one Open3D call);
  ``filter_step_map_ms_p50``: a whole map-mode step (``map_inject_k`` scattered injection,
  the storey hedge of ``filter.storeys``) on the same particles, next to
  ``filter_part_weigh_resample_inject_ms_p50`` of the paper's and
  ``filter_step_map_no_storeys_ms_p50`` (the same step without the hedge);
  ``map_likelihood_focus_ms_p50`` / ``filter_step_map_focus_ms_p50``: the same with the
  focus beams of ``filter.beam_focus`` (``filter.map_focus_beams``, 64 when that is 0),
  next to ``filter_step_map_no_focus_ms_p50`` (the configured step without them).
* ``refine_ms_p50``: one scan-to-mesh registration (``refine``: ``refine.num_points`` of a
  4096-point scan, from 0.2 m / 2 deg off) in the apartment; ``refine_error_m`` its median
  position error after registration.
* ``scancontext_query_ms_p50``: one query (descriptor of a 4096-point scan, ring-key KD-tree,
  10 candidates x 60 shifts) against a database of ``eval.scancontext_db_size`` scans simulated
  in the same world (``--quick``: 200 scans).
"""

from __future__ import annotations

import dataclasses
import logging
import statistics
import time

import numpy as np
from scipy.spatial.transform import Rotation

from mesh_mcl_ros import geometry
from mesh_mcl_ros.bench.timing import median_ms
from mesh_mcl_ros.config import Config

log = logging.getLogger(__name__)

#: World the benchmark runs in, and the walk: metres per step (1 Hz) and heading change.
WORLD = 'site'
STEP_M = 0.6
TURN_RAD = 0.08
#: Synthetic MoG: std-devs [xy, z] (m) and noise on the true mode (m); the true mode is present
#: in a share of the scans only; a "twin" decoy follows the truth one storey away (a
#: self-similar building); the other decoys are random poses; mixture weights.
MOG_SIGMAS = (0.5, 0.2)
MOG_MEAN_NOISE_M = 0.15
TRUE_MODE_PROB = 0.6
TWIN_OFFSET_M = (0.0, 0.0, 3.0)
REINIT_EVERY = 10
TRUE_WEIGHT, TWIN_WEIGHT, DECOY_WEIGHTS = 0.3, 0.3, (0.2, 0.2)


def _building(cfg: Config):
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.worlds import build_world

    return Building.from_mesh(build_world(WORLD), cfg)


def _walk(building, steps: int, rng: np.random.Generator) -> np.ndarray:
    """(steps, 7) poses: forward STEP_M per step, turning, reflected at the floor's x-y box."""
    lo = building.floor_points[:, :2].min(axis=0) + 1.0
    hi = building.floor_points[:, :2].max(axis=0) - 1.0
    pose = building.sampler.sample(1, rng)[0]
    yaw = geometry.yaw_of(pose[3:])
    out = []
    for _ in range(steps):
        out.append(pose.copy())
        yaw += TURN_RAD
        nxt = pose[:2] + STEP_M * np.array([np.cos(yaw), np.sin(yaw)])
        if np.any(nxt < lo) or np.any(nxt > hi):
            yaw += np.pi
            nxt = pose[:2] + STEP_M * np.array([np.cos(yaw), np.sin(yaw)])
        pose[:2] = nxt
        pose[3:] = geometry.quat_from_yaw(yaw)
    return np.array(out)


def _mogs(building, traj: np.ndarray, rng: np.random.Generator) -> list:
    from mesh_mcl_ros.model.mog import MoG

    top = building.floor_points[:, 2].max()
    out = []
    for pose in traj:
        twin = pose[:3] + np.asarray(TWIN_OFFSET_M)
        if twin[2] > top + 2.0:
            twin = pose[:3] - np.asarray(TWIN_OFFSET_M)
        decoys = building.sampler.sample(len(DECOY_WEIGHTS) + 1, rng)[:, :3]
        true = pose[:3] + rng.normal(0.0, MOG_MEAN_NOISE_M, 3)
        if rng.random() >= TRUE_MODE_PROB:
            true = decoys[-1]
        means = np.vstack([true, twin, decoys[:-1]])
        out.append(MoG(means, np.tile(MOG_SIGMAS, (len(means), 1)),
                       [TRUE_WEIGHT, TWIN_WEIGHT, *DECOY_WEIGHTS]))
    return out


def _run_filter(cfg: Config, building, steps: int, seed: int
                ) -> tuple[list, list, list, object]:
    """Time every step of one run, re-initialised every REINIT_EVERY steps (the paper's
    *Reinit* mode): (wall ms per step, CPU ms per step, whether it was the first step after an
    initialisation, the filter)."""
    from mesh_mcl_ros.filter import ParticleFilter

    rng = np.random.default_rng(seed)
    traj = _walk(building, steps, rng)
    mogs = _mogs(building, traj, rng)
    pf = ParticleFilter(cfg.filter, cfg.motion, building.sampler.sample, rng)
    pf.step(geometry.IDENTITY, 0.0, mogs[0])       # warm-up: imports, caches
    times, cpu, first = [], [], []
    for t in range(steps):
        fresh = t % REINIT_EVERY == 0
        if fresh:
            pf.initialize()
        delta = geometry.IDENTITY if fresh else geometry.relative(traj[t - 1], traj[t])
        t0, c0 = time.perf_counter(), time.process_time()
        est = pf.step(delta, 0.0 if fresh else 1.0, mogs[t])
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        first.append(fresh)
    err = float(np.linalg.norm(est.position - traj[-1, :3]))
    log.info('filter N=%d: final error %.2f m, converged %s', cfg.filter.num_particles, err,
             est.converged)
    return times, cpu, first, pf


def _median(values: list[float]) -> float | None:
    return float(statistics.median(values)) if values else None


def _parts(cfg: Config, pf, mog, repeats: int) -> dict[str, float]:
    """Median ms of each part of one step, on a copy of the filter's current state."""
    from sklearn.cluster import DBSCAN

    from mesh_mcl_ros.filter.dbscan import dbscan

    state = (pf.particles.copy(), pf.weights.copy())
    delta = geometry.make_pose([STEP_M, 0.0, 0.0], geometry.quat_from_yaw(TURN_RAD))

    def reset() -> None:
        pf.particles, pf.weights = state[0].copy(), state[1].copy()

    def weigh_resample_inject() -> None:
        reset()
        pf.update(mog)
        pf.resample()
        pf.inject(mog)

    positions = state[0][:, :3]
    eps, ms = cfg.filter.dbscan_eps_m, cfg.filter.dbscan_min_samples
    out = {
        'filter_part_motion_ms_p50': median_ms(lambda: pf.predict(delta, 1.0), repeats),
        'filter_part_weigh_resample_inject_ms_p50': median_ms(weigh_resample_inject, repeats),
    }
    reset()
    out['filter_part_estimate_ms_p50'] = median_ms(pf.estimate, repeats)
    out['dbscan_grid_ms_p50'] = median_ms(lambda: dbscan(positions, eps, ms), repeats)
    out['dbscan_sklearn_ms_p50'] = median_ms(
        lambda: DBSCAN(eps=eps, min_samples=ms).fit(positions), repeats)
    reset()
    return out


def _map_mode(cfg: Config, building, pf, mog, repeats: int) -> dict[str, float]:
    """Median ms of the map likelihood and of a map-mode step on the filter's particles."""
    from mesh_mcl_ros.filter import ParticleFilter
    from mesh_mcl_ros.filter.map_likelihood import BeamLikelihood
    from mesh_mcl_ros.filter.storeys import storey_hedge
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator

    rng = np.random.default_rng(5)
    sim = LidarSimulator(building.mesh_map, get_pattern(cfg.sensor), cfg.noise)
    scan = sim.scan_batch(building.sampler.sample(1, rng), rng, cfg.preprocess)[0]
    lik = BeamLikelihood(building.mesh_map, cfg.filter, rng)
    state = pf.particles.copy()
    hedge = storey_hedge(building.mesh_map, cfg)
    filters = {'filter_step_map_ms_p50': ParticleFilter(
        cfg.filter, cfg.motion, building.sampler.sample, rng, map_model=lik,
        storey_hedge=hedge)}
    if hedge is not None:   # the same step without the storey hedge, side by side
        filters['filter_step_map_no_storeys_ms_p50'] = ParticleFilter(
            cfg.filter, cfg.motion, building.sampler.sample, rng, map_model=lik)

    def step(mapped) -> None:
        mapped.particles, mapped.weights = state.copy(), np.full(len(state), 1 / len(state))
        mapped.step(geometry.IDENTITY, 0.0, mog, scan)

    # the focus beams (filter.beam_focus) side by side: on with the configured count, or 64
    focus_cfg = dataclasses.replace(cfg.filter,
                                    map_focus_beams=cfg.filter.map_focus_beams or 64)
    plain_cfg = dataclasses.replace(cfg.filter, map_focus_beams=0)
    focus = BeamLikelihood(building.mesh_map, focus_cfg, rng)
    prior = np.zeros(len(state))
    filters['filter_step_map_focus_ms_p50'] = ParticleFilter(
        focus_cfg, cfg.motion, building.sampler.sample, rng, map_model=focus,
        storey_hedge=hedge)
    filters['filter_step_map_no_focus_ms_p50'] = ParticleFilter(
        plain_cfg, cfg.motion, building.sampler.sample, rng,
        map_model=BeamLikelihood(building.mesh_map, plain_cfg, rng), storey_hedge=hedge)
    out = {'map_likelihood_ms_p50': median_ms(lambda: lik.log_likelihood(state, scan),
                                              repeats),
           'map_likelihood_focus_ms_p50': median_ms(
               lambda: focus.log_likelihood(state, scan, log_prior=prior), repeats)}
    for key, mapped in filters.items():
        out[key] = median_ms(lambda: step(mapped), repeats)
    if hedge is not None:
        out.update(_storey_test(cfg, building, hedge, sim, repeats))
    return out


def _storey_test(cfg: Config, building, hedge, sim, repeats: int) -> dict[str, float]:
    """Median ms of one step of the storey test (``filter.storey_test``, on with the
    configured beams or 512) on a cloud of ``map_storey_test_poses`` particles around a
    pose that has another storey on its line; absent where no sampled pose has one."""
    from mesh_mcl_ros.filter.map_likelihood import BeamLikelihood
    from mesh_mcl_ros.filter.storey_test import StoreyTest

    rng = np.random.default_rng(6)
    poses = building.sampler.sample(200, rng)
    has = [len(dz) > 0 for dz in hedge.shifts(poses[:, :3])]
    if not any(has):
        return {}
    pose = poses[int(np.argmax(has))]
    scan = sim.scan_batch(pose[None], rng, cfg.preprocess)[0]
    fc = dataclasses.replace(cfg.filter, map_storey_test_beams=cfg.filter.map_storey_test_beams
                             or 512, map_storey_test_threshold=1e9)
    test = StoreyTest(hedge, BeamLikelihood(building.mesh_map, fc, rng), fc, rng)
    cloud = np.repeat(pose[None], fc.map_storey_test_poses, axis=0)
    cloud[:, :2] += rng.normal(0.0, 0.2, (len(cloud), 2))
    return {'storey_test_ms_p50': median_ms(lambda: test.observe(cloud, pose[:3], scan),
                                            repeats)}


def _refine(cfg: Config, repeats: int) -> dict[str, float]:
    """Median ms and position error of :func:`mesh_mcl_ros.refine.register` on apartment
    scans of 4096 points from a pose 0.2 m / 2 deg off."""
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.refine import register
    from mesh_mcl_ros.worlds import build_world

    building = Building.from_mesh(build_world('apartment'), cfg)
    rng = np.random.default_rng(11)
    sim = LidarSimulator(building.mesh_map, get_pattern(cfg.sensor), cfg.noise)
    pre = dataclasses.replace(cfg.preprocess, num_points=4096)
    truth = building.sampler.sample(repeats, rng)
    scans = sim.scan_batch(truth, rng, pre)
    times, errors = [], []
    for pose, scan in zip(truth, scans):
        yaw = geometry.yaw_of(pose[3:]) + np.radians(2.0)
        start = geometry.make_pose(pose[:3] + [0.2 * np.cos(yaw), 0.2 * np.sin(yaw), 0.0],
                                   (geometry.rotation(pose)
                                    * Rotation.from_euler('z', 2.0, degrees=True)
                                    ).as_quat())
        t0 = time.perf_counter()
        reg = register(scan, start, building.mesh_map, cfg.refine)
        times.append((time.perf_counter() - t0) * 1e3)
        errors.append(float(np.linalg.norm(reg.pose[:3] - pose[:3])))
    return {'refine_ms_p50': float(statistics.median(times)),
            'refine_error_m': float(statistics.median(errors))}


def _scancontext_query(cfg: Config, building, quick: bool) -> dict[str, float]:
    from mesh_mcl_ros.baselines import ScanContextBaseline
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator

    ev = dataclasses.replace(cfg.eval, scancontext_db_size=200 if quick
                             else cfg.eval.scancontext_db_size)
    sim = LidarSimulator(building.mesh_map, get_pattern(cfg.sensor), cfg.noise)
    rng = np.random.default_rng(3)
    t0 = time.perf_counter()
    db = ScanContextBaseline.build(building.sampler, sim, cfg.preprocess, ev, rng)
    build_s = time.perf_counter() - t0
    queries = sim.scan_batch(building.sampler.sample(20, rng), rng, cfg.preprocess)
    times = []
    for q in queries:
        t0 = time.perf_counter()
        db.predict(q)   # a fresh scan each time: no cached match
        times.append((time.perf_counter() - t0) * 1e3)
    return {'scancontext_query_ms_p50': float(statistics.median(times)),
            'scancontext_db_size': len(db), 'scancontext_db_build_s': build_s}


def run(quick: bool) -> dict:
    cfg = Config()
    building = _building(cfg)
    steps = 20 if quick else 60
    times, cpu, first, pf = [], [], [], None
    for seed in range(1 if quick else 3):
        t, c, f, pf = _run_filter(cfg, building, steps, seed)
        times += t
        cpu += c
        first += f
    out = {
        'filter_step_ms_p50': _median(times),
        'filter_step_ms_p90': float(np.percentile(times, 90)),
        'filter_step_ms_p50_first': _median([t for t, f in zip(times, first) if f]),
        'filter_step_ms_p50_tracking': _median([t for t, f in zip(times, first) if not f]),
        'filter_step_cpu_ms_p50': _median(cpu),
    }
    mog = _mogs(building, pf.particles[:1], np.random.default_rng(9))[0]
    out.update(_parts(cfg, pf, mog, 10 if quick else 30))
    out.update(_map_mode(cfg, building, pf, mog, 10 if quick else 30))
    big = dataclasses.replace(cfg, filter=dataclasses.replace(cfg.filter,
                                                              num_particles=100_000))
    t_big, c_big, _, _ = _run_filter(big, building, 4 if quick else 12, 0)
    out['filter_step_ms_p50_n100k'] = _median(t_big)
    out['filter_step_cpu_ms_p50_n100k'] = _median(c_big)
    out.update(_refine(cfg, 10 if quick else 30))
    out.update(_scancontext_query(cfg, building, quick))
    return out
