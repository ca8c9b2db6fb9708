"""Reading one LiDAR scan from a file: PCD / PLY / XYZ / PTS / XYZN / XYZRGB (Open3D) or NPY.

The points are taken as given: sensor frame (the sensor at the origin), metres, z up -- what a
scanner or a LiDAR driver writes for one sweep. Rows with NaN or Inf (the invalid returns of
an organised PCD) are dropped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mesh_mcl_ros.errors import InputError

#: Extensions read through ``open3d.io.read_point_cloud``.
OPEN3D_EXTENSIONS = ('.pcd', '.ply', '.xyz', '.xyzn', '.xyzrgb', '.pts')


def read_scan(path: str | Path) -> np.ndarray:
    """The finite points ``(N, 3)`` float64 of the scan file ``path``.

    Raises:
        InputError: missing file, unknown extension, unreadable or empty file, an ``.npy``
            that is not ``(N, >=3)``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f'scan file {path} does not exist')
    ext = path.suffix.lower()
    if ext == '.npy':
        try:
            pts = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f'{path}: not a numpy array file ({exc})') from exc
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise InputError(f'{path}: expected an (N, 3) array, got shape {pts.shape}')
        pts = np.asarray(pts[:, :3], dtype=np.float64)
    elif ext in OPEN3D_EXTENSIONS:
        import open3d as o3d
        cloud = o3d.io.read_point_cloud(str(path), remove_nan_points=False,
                                        remove_infinite_points=False)
        pts = np.asarray(cloud.points, dtype=np.float64)
    else:
        raise InputError(f'{path}: unknown scan format "{ext}" (read: .npy, '
                         + ', '.join(OPEN3D_EXTENSIONS) + ')')
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise InputError(f'{path}: no finite point (empty or unreadable scan file)')
    return pts
