"""``locate`` benchmark group: single-scan global localization (``mesh_mcl_ros.locate``).

* ``locate_map_s_p50`` / ``locate_model_s_p50``: one ``locate`` call on a scan simulated in
  the ``apartment`` world, without a model (every floor cell x height x heading candidate)
  and with the shipped model (a grid round its MoG components), on the same scans, side by
  side; ``locate_*_candidates`` the poses scored, ``locate_*_error_m_p50`` the median
  position error of the best hypothesis and ``locate_*_success`` the share within
  :data:`SUCCESS_M` and :data:`SUCCESS_DEG` (registration accepted).
* ``locate_asbuilt_success`` / ``locate_asbuilt_error_m_p50`` (full run only): without a
  model, :data:`ASBUILT_SCANS` scans simulated in the light as-built apartment (clutter, a
  removed partition, closed doors: ``worlds.as_built``, seed 1) located in the map.
* ``locate_map_success_<world>`` / ``locate_map_s_p50_<world>`` (full run only): the same
  without a model on :data:`WORLD_SCANS` scans in each of :data:`WORLDS` (the site: ~40 s a
  scan on 2 cores).
* ``locate_real_*`` (when ``../shared/data`` holds the PCL room scans): the mesh of
  ``room_scan1.pcd`` (``mesh.reconstruct``, ``locate_real_reconstruct_s``), ``room_scan2.pcd``
  located in it without a model (``locate_real_s``), and the best hypothesis's error against
  :func:`pcl_reference_pose` (``locate_real_error_m``, ``locate_real_error_deg``).
"""

from __future__ import annotations

from pathlib import Path
import statistics
import time

import numpy as np

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config

#: The optional real data, next to the repository (``../shared/data``).
SHARED_DATA = Path(__file__).resolve().parents[3] / 'shared' / 'data'
PCL_ROOM_SCANS = SHARED_DATA / 'scans' / 'pcl_room_scans'
#: Worlds of the full run's map-only search, and scans in each.
WORLDS = ('hall', 'stairwell', 'site')
WORLD_SCANS = 3
#: Scans of the as-built run.
ASBUILT_SCANS = 10
#: A hypothesis within this of the truth counts as found.
SUCCESS_M = 0.25
SUCCESS_DEG = 2.0
#: PCL's NDT tutorial's initial guess for room_scan2 in room_scan1's frame (rotation about z,
#: radians; translation, metres): the prior of :func:`pcl_reference_pose`.
PCL_GUESS_YAW = 0.6981317
PCL_GUESS_XYZ = (1.79387, 0.720047, 0.0)


def pcl_reference_pose(scan1: np.ndarray, scan2: np.ndarray) -> np.ndarray:
    """``(7,)`` pose of scan 2's sensor in scan 1's frame by Open3D point-to-plane ICP of the
    two clouds, coarse to fine (voxels 10, 5, 2 cm), from the PCL tutorial's initial guess:
    an estimate independent of this project's code. (Open3D's FPFH + RANSAC global
    registration without the guess, then the same ICP, reaches the same pose.)"""
    import open3d as o3d
    from scipy.spatial.transform import Rotation

    def cloud(p, v):
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).voxel_down_sample(v)

    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler('z', PCL_GUESS_YAW).as_matrix()
    t[:3, 3] = PCL_GUESS_XYZ
    reg = o3d.pipelines.registration
    for voxel, thr in ((0.1, 0.5), (0.05, 0.2), (0.02, 0.05)):
        a, b = cloud(scan1, voxel), cloud(scan2, voxel)
        a.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
        t = reg.registration_icp(b, a, thr, t, reg.TransformationEstimationPointToPlane(),
                                 reg.ICPConvergenceCriteria(max_iteration=60)).transformation
    return geometry.make_pose(t[:3, 3], Rotation.from_matrix(t[:3, :3]).as_quat())


def pose_error(pose: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """Position (m) and rotation (degrees) error of ``pose`` against ``ref``."""
    return (float(np.linalg.norm(pose[:3] - ref[:3])),
            float(np.degrees(geometry.angle_between(pose[3:], ref[3:]))))


def _scans(world: str, n: int, cfg: Config, level: str = 'none'):
    """The building of ``world`` and ``n`` scans simulated at poses sampled in its as-built
    variant ``level`` (seed 0; ``none``: the map itself)."""
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.worlds import as_built, load_building_mesh

    mesh = load_building_mesh(world)
    building = Building.from_mesh(mesh, cfg)
    seen = building if level == 'none' else \
        Building.from_mesh(as_built(mesh, level, 1, cfg.floors), cfg)
    sim = LidarSimulator(seen.mesh_map, get_pattern(cfg.sensor), cfg.noise)
    rng = np.random.default_rng(0)
    poses = seen.sampler.sample(n, rng)
    return building, poses, sim.scan_batch(poses, rng, cfg.preprocess)


def _asbuilt() -> dict:
    from mesh_mcl_ros.locate import locate

    cfg = Config()
    building, poses, scans = _scans('apartment', ASBUILT_SCANS, cfg, 'light')
    errors, hits = [], []
    for i, (pose, scan) in enumerate(zip(poses, scans)):
        result = locate(scan, building.mesh_map, cfg, seed=i)
        err_m, err_deg = pose_error(result.best.pose, pose)
        errors.append(err_m)
        hits.append(err_m < SUCCESS_M and err_deg < SUCCESS_DEG and result.best.accepted)
    return {'locate_asbuilt_success': float(np.mean(hits)),
            'locate_asbuilt_error_m_p50': statistics.median(errors)}


def _worlds() -> dict:
    from mesh_mcl_ros.locate import locate

    cfg = Config()
    out: dict = {}
    for world in WORLDS:
        building, poses, scans = _scans(world, WORLD_SCANS, cfg)
        times, hits = [], []
        for i, (pose, scan) in enumerate(zip(poses, scans)):
            t0 = time.perf_counter()
            result = locate(scan, building.mesh_map, cfg, seed=i)
            times.append(time.perf_counter() - t0)
            err_m, err_deg = pose_error(result.best.pose, pose)
            hits.append(err_m < SUCCESS_M and err_deg < SUCCESS_DEG and result.best.accepted)
        out[f'locate_map_success_{world}'] = float(np.mean(hits))
        out[f'locate_map_s_p50_{world}'] = statistics.median(times)
    return out


def _simulated(n: int) -> dict:
    from mesh_mcl_ros.config import ASSETS_DIR
    from mesh_mcl_ros.locate import locate
    from mesh_mcl_ros.model.observation import ObservationModel

    cfg = Config()
    building, poses, scans = _scans('apartment', n, cfg)
    mesh_map = building.mesh_map
    model_path = ASSETS_DIR / 'apartment.pt'
    sources = {'map': None}
    if model_path.is_file():
        sources['model'] = ObservationModel.load(model_path, mesh_fingerprint=mesh_map.fingerprint,
                                                 mesh_map=mesh_map)
    out: dict = {}
    for name, model in sources.items():
        times, errors, hits, cands = [], [], [], []
        for i, (pose, scan) in enumerate(zip(poses, scans)):
            t0 = time.perf_counter()
            result = locate(scan, mesh_map, cfg, model=model, seed=i)
            times.append(time.perf_counter() - t0)
            err_m, err_deg = pose_error(result.best.pose, pose)
            errors.append(err_m)
            hits.append(err_m < SUCCESS_M and err_deg < SUCCESS_DEG and result.best.accepted)
            cands.append(result.candidates)
        out[f'locate_{name}_s_p50'] = statistics.median(times)
        out[f'locate_{name}_candidates'] = int(statistics.median(cands))
        out[f'locate_{name}_error_m_p50'] = statistics.median(errors)
        out[f'locate_{name}_success'] = float(np.mean(hits))
    if 'locate_model_s_p50' in out:
        out['locate_map_vs_model_time_ratio'] = (out['locate_map_s_p50']
                                                 / out['locate_model_s_p50'])
    return out


def _real() -> dict:
    from mesh_mcl_ros.lidar.scan_files import read_scan
    from mesh_mcl_ros.locate import locate
    from mesh_mcl_ros.mesh import MeshMap
    from mesh_mcl_ros.mesh.reconstruct import mesh_from_scan

    scan1 = read_scan(PCL_ROOM_SCANS / 'room_scan1.pcd')
    scan2 = read_scan(PCL_ROOM_SCANS / 'room_scan2.pcd')
    ref = pcl_reference_pose(scan1, scan2)
    t0 = time.perf_counter()
    mesh = mesh_from_scan(scan1)
    rec_s = time.perf_counter() - t0
    mesh_map = MeshMap(mesh.vertices, mesh.faces)
    t0 = time.perf_counter()
    result = locate(scan2, mesh_map, Config(), seed=0)
    loc_s = time.perf_counter() - t0
    err_m, err_deg = pose_error(result.best.pose, ref)
    return {'locate_real_reconstruct_s': rec_s, 'locate_real_s': loc_s,
            'locate_real_candidates': int(result.candidates),
            'locate_real_error_m': err_m, 'locate_real_error_deg': err_deg,
            'locate_real_registered': bool(result.best.accepted)}


def run(quick: bool) -> dict:
    out = _simulated(3 if quick else 10)
    if not quick:
        out.update(_asbuilt())
        out.update(_worlds())
    if (PCL_ROOM_SCANS / 'room_scan1.pcd').is_file():
        out.update(_real())
    return out
