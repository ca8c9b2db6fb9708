"""Reading building meshes: PLY/OBJ/STL/GLB/OFF through trimesh, IFC through ifcopenshell.

Every mesh returned is one :class:`trimesh.Trimesh` in metres with z up. Files are used as
stored: no axis conversion is applied (a glTF/GLB exported y-up must be rotated beforehand).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
import tempfile
import zipfile

import numpy as np
import trimesh

from mesh_mcl_ros.errors import MeshLoadError

log = logging.getLogger(__name__)

#: Extensions read through trimesh (scenes are concatenated into one mesh).
TRIMESH_EXTENSIONS = ('.ply', '.obj', '.stl', '.glb', '.gltf', '.off')
#: Extensions read through ifcopenshell's geometry iterator.
IFC_EXTENSIONS = ('.ifc', '.ifczip')
#: IFC entity types left out of the map: room volumes and the voids cut for doors/windows.
#: IfcFurnishingElement (and its IFC4 subtypes IfcFurniture, IfcSystemFurnitureElement) is
#: left out too: on a construction site it does not exist yet, in an occupied building it
#: moves (issue 10); the as-built clutter of the evaluation stands for it.
IFC_EXCLUDED_TYPES = ('IfcSpace', 'IfcOpeningElement', 'IfcFurnishingElement')
#: Mesh metadata of an IFC load: triangles per IFC class merged, elements per class left out.
IFC_CLASSES_KEY = 'ifc_classes'
IFC_EXCLUDED_KEY = 'ifc_excluded'
#: A horizontal extent above this (metres) means the file is not in metres (a 2 km building
#: does not exist; 2,000 mm is a small room).
MAX_HORIZONTAL_EXTENT_M = 2000.0
#: A vertical extent above this means millimetres too (storeys would be ~2,700 units high;
#: the tallest building is 828 m).
MAX_VERTICAL_EXTENT_M = 1000.0


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Load a building mesh as one triangle mesh in metres.

    Args:
        path: ``.ply``, ``.obj``, ``.stl``, ``.glb``/``.gltf``, ``.off`` (trimesh; scenes are
            concatenated with their node transforms) or ``.ifc``/``.ifczip`` (ifcopenshell,
            world coordinates, ``IfcSpace`` and ``IfcOpeningElement`` left out).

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
        mesh = _load_ifc(path)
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


def _load_ifc(path: Path) -> trimesh.Trimesh:
    try:
        import ifcopenshell
        import ifcopenshell.geom
    except ImportError as exc:
        raise MeshLoadError(
            'reading IFC needs ifcopenshell: pip install ifcopenshell==0.9.0.post1') from exc
    if path.suffix.lower() == '.ifczip':
        with tempfile.TemporaryDirectory() as tmp:
            return _load_ifc_file(_unzip_ifc(path, Path(tmp)), ifcopenshell)
    return _load_ifc_file(path, ifcopenshell)


def _unzip_ifc(path: Path, tmp: Path) -> Path:
    try:
        with zipfile.ZipFile(path) as zf:
            members = [n for n in zf.namelist() if n.lower().endswith('.ifc')]
            if not members:
                raise MeshLoadError(f'{path}: the archive holds no .ifc file')
            target = tmp / Path(members[0]).name
            target.write_bytes(zf.read(members[0]))
            return target
    except zipfile.BadZipFile as exc:
        raise MeshLoadError(f'{path}: not a valid .ifczip archive ({exc})') from exc


def _load_ifc_file(path: Path, ifcopenshell) -> trimesh.Trimesh:
    try:
        model = ifcopenshell.open(str(path))
    except Exception as exc:
        raise MeshLoadError(f'{path}: not a readable IFC file ({exc})') from exc
    settings = ifcopenshell.geom.settings()
    settings.set('use-world-coords', True)  # vertices in metres, in the project frame
    excluded = [e for t in IFC_EXCLUDED_TYPES for e in model.by_type(t)]
    iterator = ifcopenshell.geom.iterator(
        settings, model, max(1, os.cpu_count() or 1), exclude=excluded)
    # The (multi-threaded) iterator yields elements in a varying order: collect them and
    # merge in GlobalId order, so that every load gives the same mesh (and fingerprint).
    elements = []
    if iterator.initialize():
        while True:
            shape = iterator.get()
            geometry = shape.geometry
            v = np.asarray(geometry.verts, dtype=np.float64).reshape(-1, 3)
            f = np.asarray(geometry.faces, dtype=np.int64).reshape(-1, 3)
            if len(f):
                elements.append((str(shape.guid), int(shape.id), v, f, str(shape.type)))
            if not iterator.next():
                break
    elements.sort(key=lambda e: (e[0], e[1]))
    vertices, faces, offset = [], [], 0
    classes: dict[str, int] = {}
    for _, _, v, f, kind in elements:
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
        classes[kind] = classes.get(kind, 0) + len(f)
    if not faces:
        raise MeshLoadError(
            f'{path}: the IFC model has no element geometry (only spaces/openings?); '
            'export it with 3-D body representations')
    mesh = trimesh.Trimesh(np.vstack(vertices), np.vstack(faces), process=True)
    # what went in and what was left out, for `mesh-mcl inspect`
    mesh.metadata[IFC_CLASSES_KEY] = dict(sorted(classes.items()))
    left_out: dict[str, int] = {}
    for e in excluded:
        left_out[e.is_a()] = left_out.get(e.is_a(), 0) + 1
    mesh.metadata[IFC_EXCLUDED_KEY] = dict(sorted(left_out.items()))
    return mesh
