"""Small building meshes built in code, and scans simulated in them (shared by tests)."""

from __future__ import annotations

import numpy as np
import trimesh

from mesh_mcl_ros.config import Config, NoiseConfig
from mesh_mcl_ros.geometry import quat_from_yaw
from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
from mesh_mcl_ros.mesh.scene import MeshMap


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
    """Two 10 x 6 m storeys of solid slabs and walls, alike but for one pillar each (storey
    0 at (-2, -1), storey 1 at (2, 1)): the same x, y gives nearly the same scan on both."""
    parts = []
    for level in range(levels + 1):
        top = level * PITCH
        parts.append(solid([-5.2, -3.2, top - 0.25], [5.2, 3.2, top]))
    for level, pillar in ((0, (-2.0, -1.0)), (1, (2.0, 1.0)))[:levels]:
        z0, z1 = level * PITCH, level * PITCH + PITCH - 0.25
        parts += [solid([-5.2, -3.2, z0], [-5.0, 3.2, z1]), solid([5.0, -3.2, z0], [5.2, 3.2, z1]),
                  solid([-5.0, -3.2, z0], [5.0, -3.0, z1]), solid([-5.0, 3.0, z0], [5.0, 3.2, z1]),
                  solid([pillar[0] - 0.3, pillar[1] - 0.3, z0],
                        [pillar[0] + 0.3, pillar[1] + 0.3, z1])]
    return MeshMap.from_trimesh(trimesh.util.concatenate(parts))
