"""Building meshes: loading, the ray-casting map, floors, navigable volume, pose sampling."""

from mesh_mcl_ros.mesh.building import Building, storey_heights
from mesh_mcl_ros.mesh.floors import extract_floors, find_floors, floor_grid
from mesh_mcl_ros.mesh.loading import check_mesh, load_mesh
from mesh_mcl_ros.mesh.poses import PoseSampler
from mesh_mcl_ros.mesh.scene import MeshMap
from mesh_mcl_ros.mesh.volume import clearance_above, navigable_volume

__all__ = [
    'Building', 'MeshMap', 'PoseSampler', 'check_mesh', 'clearance_above', 'extract_floors',
    'find_floors', 'floor_grid', 'load_mesh', 'navigable_volume', 'storey_heights',
]
