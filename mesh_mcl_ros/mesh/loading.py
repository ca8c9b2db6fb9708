"""Reading building meshes: PLY/OBJ/STL/GLB/OFF through trimesh, IFC through ifcopenshell.

Every mesh returned is one :class:`trimesh.Trimesh` in metres with z up. Mesh files are
multiplied by ``mesh.scale`` (their unit in metres) and turned onto z up from ``mesh.up_axis``:
``auto`` reads glTF/GLB as y up (the glTF 2.0 specification's axes, what Blender and most
BIM viewers write) and everything else as z up (PLY/OBJ/STL carry no axis convention; most
scanning and BIM tools write z up; one read z up that looks y up is warned about,
:func:`warn_if_y_up`). :func:`save_mesh` writes glTF/GLB y up in turn, so the
round trip is exact. IFC files are converted by ifcopenshell from their declared length unit
and are z up by definition, so both options must stay at their defaults for them.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import trimesh

from mesh_mcl_ros.config import MeshConfig
from mesh_mcl_ros.errors import ConfigError, MeshLoadError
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
#: Formats whose up axis is +y by specification (glTF 2.0, "Coordinate System and Units").
Y_UP_EXTENSIONS = ('.glb', '.gltf')
#: Rotation taking y-up coordinates to z-up: +90 deg about x, ``(x, y, z) -> (x, -z, y)``.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0],
                         [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
#: A mesh read z up whose area facing +-y exceeds this times its area facing +-z is warned
#: about as probably y up (:func:`warn_if_y_up`; z-up buildings measured 0.25-0.67).
Y_UP_AREA_RATIO = 1.25
#: Values of ``mesh.up_axis``.
UP_AXES = ('auto', 'z', 'y')


def file_up_axis(path: str | Path, cfg: MeshConfig | None = None) -> str:
    """``'y'`` or ``'z'``: the up axis a mesh file is read with (module docstring)."""
    cfg = cfg or MeshConfig()
    if cfg.up_axis not in UP_AXES:
        raise ConfigError(f'mesh.up_axis must be one of {", ".join(UP_AXES)}, got '
                          f'"{cfg.up_axis}"')
    if cfg.up_axis != 'auto':
        return cfg.up_axis
    return 'y' if Path(path).suffix.lower() in Y_UP_EXTENSIONS else 'z'


def save_mesh(mesh: trimesh.Trimesh, path: str | Path) -> Path:
    """Write a z-up map mesh so that :func:`load_mesh` (``mesh.up_axis: auto``) reads it back
    unchanged: glTF/GLB turned to y up, other formats as they are."""
    path = Path(path)
    if path.suffix.lower() in Y_UP_EXTENSIONS:
        mesh = mesh.copy()
        mesh.apply_transform(np.linalg.inv(Y_UP_TO_Z_UP))
    mesh.export(path)
    return path


def load_mesh(path: str | Path, cfg: MeshConfig | None = None) -> trimesh.Trimesh:
    """Load a building mesh as one triangle mesh in metres.

    Args:
        path: ``.ply``, ``.obj``, ``.stl``, ``.glb``/``.gltf``, ``.off`` (trimesh; scenes are
            concatenated with their node transforms) or ``.ifc``/``.ifczip``
            (:func:`mesh_mcl_ros.mesh.ifc.load_ifc`: world coordinates, the classes of
            ``cfg.ifc_exclude`` left out, elements oriented outward, door leaves as a layer).
        cfg: the ``mesh`` config section (``scale``, ``up_axis``, IFC options); default
            ``MeshConfig()``.

    Returns:
        ``trimesh.Trimesh`` with vertices ``(V, 3)`` float64 metres and faces ``(F, 3)``.

    Raises:
        MeshLoadError: missing file, unsupported extension, unreadable or empty mesh,
            non-finite vertices, or a mesh whose size says it is in millimetres.
        ConfigError: ``mesh.scale <= 0``, an unknown ``mesh.up_axis``, or either changed for
            an IFC file.
    """
    path = Path(path)
    cfg = cfg or MeshConfig()
    if not (np.isfinite(cfg.scale) and cfg.scale > 0):
        raise ConfigError(f'mesh.scale must be > 0 (the unit of the file in metres), got '
                          f'{cfg.scale}')
    if not path.is_file():
        raise MeshLoadError(f'mesh file {path} does not exist; check the path')
    ext = path.suffix.lower()
    if ext in IFC_EXTENSIONS:
        if cfg.scale != 1.0 or cfg.up_axis not in ('auto', 'z'):
            raise ConfigError(f'{path}: mesh.scale and mesh.up_axis apply to mesh files; an '
                              'IFC file is converted from its declared unit and is z up '
                              '(leave them at 1 and auto)')
        mesh = load_ifc(path, cfg)
    elif ext in TRIMESH_EXTENSIONS:
        mesh = _load_trimesh(path)
        if file_up_axis(path, cfg) == 'y':
            mesh.apply_transform(Y_UP_TO_Z_UP)
        elif cfg.up_axis == 'auto':
            warn_if_y_up(mesh, str(path))
        if cfg.scale != 1.0:
            mesh.apply_scale(cfg.scale)
    else:
        raise MeshLoadError(
            f'{path}: unsupported mesh format "{ext}"; use one of '
            f'{", ".join(TRIMESH_EXTENSIONS + IFC_EXTENSIONS)} (convert it with e.g. MeshLab)')
    check_mesh(mesh, str(path))
    log.info('loaded %s: %d vertices, %d faces, extent %s m', path, len(mesh.vertices),
             len(mesh.faces), np.round(mesh.extents, 2).tolist())
    return mesh


def facing_areas(mesh: trimesh.Trimesh, cos_min: float = 0.9) -> np.ndarray:
    """``(3,)`` m^2 of triangles facing along +-x, +-y, +-z (|normal component| > cos_min)."""
    normals, areas = np.asarray(mesh.face_normals), np.asarray(mesh.area_faces)
    return np.array([areas[np.abs(normals[:, i]) > cos_min].sum() for i in range(3)])


def warn_if_y_up(mesh: trimesh.Trimesh, name: str = 'mesh') -> bool:
    """Warn when a mesh read z up looks y up (Blender's OBJ export, phone scans): in a
    building the floors and ceilings face +-z and outweigh the walls facing either
    horizontal axis (1.5-4x in the benchmark worlds and the FZK-Haus); read sideways, the
    floors face +-y. Returns whether it warned (area facing y > ``Y_UP_AREA_RATIO`` x z)."""
    x, y, z = facing_areas(mesh)
    if y > Y_UP_AREA_RATIO * z and y > x:
        log.warning('%s looks y up: %.0f m^2 of it faces +-y, %.0f m^2 +-z (floors and '
                    'ceilings face up in a building); read z up, its walls would be floors. '
                    'Load it with --set mesh.up_axis=y, or mesh.up_axis=z to keep it as it is '
                    'and silence this', name, y, z)
        return True
    return False


def check_mesh(mesh: trimesh.Trimesh, name: str = 'mesh') -> None:
    """Refuse meshes unusable as a map: empty, non-finite, or apparently in mm or cm.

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
        size = lambda k: np.round(extent * k, 1).tolist()   # noqa: E731
        raise MeshLoadError(
            f'{name}: extent {np.round(extent, 1).tolist()} units looks like millimetres or '
            f'centimetres, not metres: with --set mesh.scale=0.001 it is {size(0.001)} m, '
            f'with mesh.scale=0.01 {size(0.01)} m; load it with the scale that gives the '
            "building's size (an IFC file: one element lies far from the building, e.g. at "
            'a survey point; remove it)')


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
