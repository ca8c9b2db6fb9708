"""Small building meshes built in code, and scans simulated in them (shared by tests)."""

from __future__ import annotations

import numpy as np
import trimesh

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config, FilterConfig, NoiseConfig
from mesh_mcl_ros.geometry import quat_from_yaw
from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
from mesh_mcl_ros.mesh.scene import MeshMap
from mesh_mcl_ros.model.mog import MoG


def l_room() -> trimesh.Trimesh:
    """An L-shaped floor plan (10 x 6 m with a 4 x 3 m notch) 3 m high, plus a pillar: no
    symmetry, so one pose fits the scan."""
    big = trimesh.creation.box(extents=(10.0, 6.0, 3.0))
    big.apply_translation((0, 0, 1.5))
    notch = trimesh.creation.box(extents=(4.0, 3.0, 3.0))
    notch.apply_translation((3.0, 1.5, 1.5))
    pillar = trimesh.creation.box(extents=(0.6, 0.6, 3.0))
    pillar.apply_translation((-2.0, -1.0, 1.5))
    return trimesh.util.concatenate([big, notch, pillar])


def corridor(length: float = 60.0, width: float = 2.0) -> trimesh.Trimesh:
    """A long featureless corridor along x (no end walls within the sensor's range)."""
    box = trimesh.creation.box(extents=(length, width, 3.0))
    box.apply_translation((0, 0, 1.5))
    return box


def scan_at(mesh_map: MeshMap, position, yaw: float, rng: np.random.Generator,
            noise: NoiseConfig | None = None) -> np.ndarray:
    """One preprocessed scan (sensor frame) of the default sensor at ``position``, ``yaw``."""
    cfg = Config()
    sim = LidarSimulator(mesh_map, get_pattern(cfg.sensor), noise or cfg.noise)
    pose = np.concatenate([np.asarray(position, float)[None], quat_from_yaw(np.array([yaw]))],
                          axis=1)
    return sim.scan_batch(pose, rng, cfg.preprocess)[0]


PITCH = 3.0     # storey pitch: 0.25 m slabs, 2.75 m clear


def solid(lo, hi) -> trimesh.Trimesh:
    """A solid box from corner ``lo`` to corner ``hi``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation((lo + hi) / 2)
    return box


def two_storeys(levels: int = 2) -> MeshMap:
    """Two (``levels`` up to 3) 10 x 6 m storeys of solid slabs and walls, alike but for one
    pillar each (storey 0 at (-2, -1), storey 1 at (2, 1), storey 2 at (0, -2)): the same x,
    y gives nearly the same scan on all."""
    parts = []
    for level in range(levels + 1):
        top = level * PITCH
        parts.append(solid([-5.2, -3.2, top - 0.25], [5.2, 3.2, top]))
    for level, pillar in ((0, (-2.0, -1.0)), (1, (2.0, 1.0)), (2, (0.0, -2.0)))[:levels]:
        z0, z1 = level * PITCH, level * PITCH + PITCH - 0.25
        parts += [solid([-5.2, -3.2, z0], [-5.0, 3.2, z1]), solid([5.0, -3.2, z0], [5.2, 3.2, z1]),
                  solid([-5.0, -3.2, z0], [5.0, -3.0, z1]), solid([-5.0, 3.0, z0], [5.0, 3.2, z1]),
                  solid([pillar[0] - 0.3, pillar[1] - 0.3, z0],
                        [pillar[0] + 0.3, pillar[1] + 0.3, z1])]
    return MeshMap.from_trimesh(trimesh.util.concatenate(parts))


def pose(x, y, z, yaw=0.0) -> np.ndarray:
    """A pose ``[x, y, z, qx, qy, qz, qw]`` with heading ``yaw`` (rad)."""
    return np.concatenate([[x, y, z], quat_from_yaw(np.array([yaw]))[0]])


def follow_a_model_one_storey_too_low(mesh_map: MeshMap, cfg: FilterConfig
                                      ) -> tuple[np.ndarray, object]:
    """In :func:`two_storeys`, 15 scans at the true pose on storey 1 while the MoG puts the
    robot at the right x, y and heading on storey 0; a map-mode filter (``cfg``, with the
    storey hedge) starts from a cloud spread over storey 0. Returns (truth pose, the last
    estimate)."""
    from mesh_mcl_ros.filter import ParticleFilter
    from mesh_mcl_ros.filter.map_likelihood import BeamLikelihood
    from mesh_mcl_ros.filter.storeys import storey_hedge

    truth = pose(-3.0, 1.0, PITCH + 0.7, 0.4)
    rng = np.random.default_rng(3)
    scans = [scan_at(mesh_map, truth[:3], 0.4, rng) for _ in range(15)]
    mog = MoG(np.array([truth[:3] - [0.0, 0.0, PITCH]]), np.array([[0.5, 0.5]]),
              np.array([1.0]), 0.9, yaws=np.array([0.4]), yaw_sigma=np.radians(10.0),
              groups=np.array([0]))

    def ground_floor(n, r):  # the initial cloud, all on storey 0
        xy = np.column_stack([r.uniform(-4.5, 4.5, n), r.uniform(-2.5, 2.5, n)])
        return np.column_stack([xy, np.full(n, 0.7), quat_from_yaw(r.uniform(-np.pi, np.pi, n))])

    r = np.random.default_rng(7)
    pf = ParticleFilter(cfg, Config().motion, ground_floor, r,
                        map_model=BeamLikelihood(mesh_map, cfg, r),
                        storey_hedge=storey_hedge(mesh_map, Config(), cfg))
    for scan in scans:
        est = pf.step(geometry.IDENTITY.copy(), 0.0, mog, scan)
    return truth, est


def storey_without_and_with(mesh_map: MeshMap, key: str, on, **fixed
                            ) -> tuple[np.ndarray, float, object]:
    """:func:`follow_a_model_one_storey_too_low` with the filter setting ``key`` 0 and then
    ``on`` (500 particles, DBSCAN min 20, ``fixed`` settings): (truth pose, the last
    estimate's z without it, the last estimate with it)."""
    out = []
    for value in (0, on):
        cfg = FilterConfig(num_particles=500, dbscan_min_samples=20, **{key: value}, **fixed)
        truth, est = follow_a_model_one_storey_too_low(mesh_map, cfg)
        out.append(est)
    return truth, float(out[0].position[2]), out[1]
