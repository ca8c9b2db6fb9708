"""A mesh from a scan: screened Poisson surface reconstruction (Kazhdan & Hoppe 2013, Open3D).

For a room or floor that was scanned but has no BIM model -- and for checking the pipeline on
real scans, where the map is built from one scan and another scan is localized in it
(``mesh-mcl reconstruct``, ``mesh-mcl locate``). Normals come from a local fit of every
point's neighbours and are turned towards the sensor (the origin of a sensor-frame scan), so
every surface faces the free space the sensor stood in, as a building mesh's faces do.
Poisson closes holes with surfaces that nothing measured; the vertices whose sample density
is in the lowest ``trim_quantile`` (Open3D's density output) are removed, which drops most of
them.
"""

from __future__ import annotations

import numpy as np
import trimesh

from mesh_mcl_ros.errors import InputError

#: Octree depth of the Poisson solve (9: ~1 cm cells for a 5 m room, ~3 s for 100k points).
POISSON_DEPTH = 9
#: Share of the vertices with the lowest sample density removed.
TRIM_QUANTILE = 0.05
#: Neighbourhood of the normal fit: radius (metres) and at most this many neighbours.
NORMAL_RADIUS_M = 0.1
NORMAL_MAX_NN = 30
#: Points are thinned to one per voxel of this size first (metres; 0: all points).
VOXEL_M = 0.0


def mesh_from_scan(points: np.ndarray, depth: int = POISSON_DEPTH,
                   trim_quantile: float = TRIM_QUANTILE, voxel_m: float = VOXEL_M,
                   sensor: np.ndarray | None = None) -> trimesh.Trimesh:
    """Triangle mesh of the scan ``points`` ``(N, 3)`` (metres; the sensor at ``sensor``,
    default the origin) by screened Poisson reconstruction (module docstring)."""
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 100:
        raise InputError(f'a mesh needs at least 100 finite scan points, got {len(pts)}')
    if not 0.0 <= trim_quantile < 1.0:
        raise InputError(f'trim_quantile must lie in [0, 1), got {trim_quantile}')
    if not 4 <= depth <= 12:
        raise InputError(f'the Poisson depth must lie in [4, 12], got {depth}')
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if voxel_m > 0:
        cloud = cloud.voxel_down_sample(voxel_m)
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS_M, max_nn=NORMAL_MAX_NN)
    cloud.estimate_normals(search)
    centre = np.zeros(3) if sensor is None else np.asarray(sensor, dtype=np.float64)
    cloud.orient_normals_towards_camera_location(centre)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            cloud, depth=depth)
    density = np.asarray(density)
    if trim_quantile > 0 and len(density):
        mesh.remove_vertices_by_mask(density < np.quantile(density, trim_quantile))
    mesh.remove_unreferenced_vertices()
    faces = np.asarray(mesh.triangles, dtype=np.int64)
    if len(faces) == 0:
        raise InputError('the Poisson reconstruction gave no surface (too few points?)')
    return trimesh.Trimesh(np.asarray(mesh.vertices), faces, process=False)
