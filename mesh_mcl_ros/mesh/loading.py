"""Reading building meshes: PLY/OBJ/STL/GLB/OFF through trimesh, IFC through ifcopenshell.

Every mesh returned is one :class:`trimesh.Trimesh` in metres with z up. Files are used as
stored: no axis conversion is applied (a glTF/GLB exported y-up must be rotated beforehand).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import trimesh

from mesh_mcl_ros.config import MeshConfig
from mesh_mcl_ros.errors import MeshLoadError
from mesh_mcl_ros.mesh.ifc import (  # noqa: F401  (re-exported: the IFC metadata keys)
    DOOR_COUNT_KEY, DOOR_LEAVES_KEY, IFC_CLASSES_KEY, IFC_EXCLUDED_KEY, load_ifc, SPACES_KEY)

log = logging.getLogger(__name__)

#: Extensions read through trimesh (scenes are concatenated into one mesh).
TRIMESH_EXTENSIONS = ('.ply', '.obj', '.stl', '.glb', '.gltf', '.off')
#: Extensions read through ifcopenshell's geometry iterator.
IFC_EXTENSIONS = ('.ifc', '.ifczip')
#: A horizontal extent above this (metres) means the file is not in metres (a 2 km building
#: does not exist; 2,000 mm is a small room).
MAX_HORIZONTAL_EXTENT_M = 2000.0
#: A vertical extent above this means millimetres too (storeys would be ~2,700 units high;
#: the tallest building is 828 m).
MAX_VERTICAL_EXTENT_M = 1000.0


def load_mesh(path: str | Path, cfg: MeshConfig | None = None) -> trimesh.Trimesh:
    """Load a building mesh as one triangle mesh in metres.

    Args:
        path: ``.ply``, ``.obj``, ``.stl``, ``.glb``/``.gltf``, ``.off`` (trimesh; scenes are
            concatenated with their node transforms) or ``.ifc``/``.ifczip``
            (:func:`mesh_mcl_ros.mesh.ifc.load_ifc`: world coordinates, the classes of
            ``cfg.ifc_exclude`` left out, elements oriented outward, door leaves as a layer).
        cfg: the ``mesh`` config section (IFC options); default ``MeshConfig()``.

    Returns:
        ``trimesh.Trimesh`` with vertices ``(V, 3)`` float64 metres and faces ``(F, 3)``.

    Raises:
        MeshLoadError: missing file, unsupported extension, unreadable or empty mesh,
            non-finite vertices, or a mesh whose size says it is in millimetres.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshLoadError(f'mesh file {path} does not exist; check the path')
    ext = path.suffix.lower()
    if ext in IFC_EXTENSIONS:
        mesh = load_ifc(path, cfg)
    elif ext in TRIMESH_EXTENSIONS:
        mesh = _load_trimesh(path)
    else:
        raise MeshLoadError(
            f'{path}: unsupported mesh format "{ext}"; use one of '
            f'{", ".join(TRIMESH_EXTENSIONS + IFC_EXTENSIONS)} (convert it with e.g. MeshLab)')
    check_mesh(mesh, str(path))
    log.info('loaded %s: %d vertices, %d faces, extent %s m', path, len(mesh.vertices),
             len(mesh.faces), np.round(mesh.extents, 2).tolist())
    return mesh


def check_mesh(mesh: trimesh.Trimesh, name: str = 'mesh') -> None:
    """Refuse meshes unusable as a map: empty, non-finite, or apparently in millimetres.

    Raises:
        MeshLoadError: with a message saying how to fix the file.
    """
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise MeshLoadError(
            f'{name}: the mesh has no triangles; export the building as a surface mesh '
            '(a point cloud is not a map)')
    vertices = np.asarray(mesh.vertices)
    if not np.isfinite(vertices).all():
        raise MeshLoadError(f'{name}: the mesh has NaN/Inf vertices; repair it (e.g. MeshLab)')
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    if extent[:2].max() > MAX_HORIZONTAL_EXTENT_M or extent[2] > MAX_VERTICAL_EXTENT_M:
        raise MeshLoadError(
            f'{name}: extent {np.round(extent, 1).tolist()} units looks like millimetres, '
            'not metres; scale the mesh by 0.001 (e.g. trimesh: mesh.apply_scale(0.001))')


def _load_trimesh(path: Path) -> trimesh.Trimesh:
    try:
        mesh = trimesh.load(str(path), force='mesh')
    except Exception as exc:  # trimesh raises many types for garbage input
        raise MeshLoadError(
            f'{path}: not a readable {path.suffix} mesh ({type(exc).__name__}: {exc}); '
            'check the file is a triangle mesh') from exc
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshLoadError(
            f'{path}: holds no triangles (got {type(mesh).__name__}); '
            'export the building as a surface mesh')
    return mesh
