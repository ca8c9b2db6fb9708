"""The map: a triangle mesh and one Open3D ``RaycastingScene`` built from it once."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh

from mesh_mcl_ros.errors import InputError
from mesh_mcl_ros.mesh.loading import check_mesh, load_mesh


class MeshMap:
    """A building mesh ready for ray casting.

    Open3D casts in float32. To keep millimetre precision for georeferenced meshes (coordinates
    of 10^5..10^6 m), the scene is built on vertices shifted by :attr:`offset` (the rounded
    centre of the bounds); :meth:`cast` applies the same shift, so callers never see it.

    Attributes:
        vertices: ``(V, 3)`` float64, metres, map frame.
        faces: ``(F, 3)`` int64 vertex indices.
        fingerprint: sha256 hex of the mesh's triangles, independent of vertex, face and
            element order (:func:`mesh_fingerprint`); exported models store it and refuse
            another mesh.
        legacy_fingerprint: sha256 of the ``vertices`` (float64) + ``faces`` (int64) bytes in
            stored order, the fingerprint of models exported before the order-independent
            one (:meth:`matches` accepts both).
        bounds: ``(2, 3)`` float64, ``[min, max]`` corner, metres.
        face_normals: ``(F, 3)`` float64 unit normals (right-hand winding).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.faces) == 0:
            raise InputError('a MeshMap needs vertices (V, 3) and at least one face (F, 3)')
        self.fingerprint = mesh_fingerprint(self.vertices, self.faces)
        digest = hashlib.sha256()
        digest.update(self.vertices.tobytes())
        digest.update(self.faces.tobytes())
        self.legacy_fingerprint = digest.hexdigest()
        self.bounds = np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])
        self.offset = np.round(self.bounds.mean(axis=0))
        tri = self.vertices[self.faces]
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(normals, axis=1, keepdims=True)
        self.face_normals = np.divide(normals, norm, out=np.zeros_like(normals), where=norm > 0)
        self._build_scene()

    @property
    def fingerprints(self) -> tuple[str, str]:
        """The fingerprints a stored model or checkpoint may carry for this mesh."""
        return self.fingerprint, self.legacy_fingerprint

    def matches(self, fingerprint: str) -> bool:
        """Whether ``fingerprint`` (stored in a model or checkpoint) names this mesh."""
        return fingerprint in (self.fingerprint, self.legacy_fingerprint)

    def _build_scene(self) -> None:
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor((self.vertices - self.offset).astype(np.float32)),
            o3d.core.Tensor(self.faces.astype(np.uint32)))

    def __getstate__(self) -> dict:
        """Pickles without the Open3D scene (DataLoader workers, multiprocessing spawn)."""
        state = self.__dict__.copy()
        del state['_scene']
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._build_scene()

    @classmethod
    def from_trimesh(cls, mesh: trimesh.Trimesh) -> MeshMap:
        """Build from a loaded mesh (checked like :func:`load_mesh` output)."""
        check_mesh(mesh)
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces))

    @classmethod
    def from_file(cls, path: str | Path) -> MeshMap:
        """:func:`load_mesh` then :meth:`from_trimesh`."""
        return cls.from_trimesh(load_mesh(path))

    def to_trimesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)

    def _rays(self, origins: np.ndarray, directions: np.ndarray) -> o3d.core.Tensor:
        origins = np.asarray(origins, dtype=np.float64)
        directions = np.asarray(directions)
        if origins.ndim != 2 or origins.shape[1] != 3 or directions.shape != origins.shape:
            raise InputError(
                f'rays need origins and directions of one shape (N, 3); got {origins.shape} '
                f'and {directions.shape}')
        rays = np.empty((len(origins), 6), dtype=np.float32)
        rays[:, :3] = origins - self.offset
        rays[:, 3:] = directions
        return o3d.core.Tensor(rays)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """First-hit distance of every ray, vectorised (one Open3D call).

        Args:
            origins: ``(N, 3)`` metres, map frame.
            directions: ``(N, 3)`` unit vectors (the distance unit is their length).

        Returns:
            ``(N,)`` float32 distances in metres; ``inf`` where the ray hits nothing.
        """
        return self._scene.cast_rays(self._rays(origins, directions))['t_hit'].numpy()

    def cast_fans(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """First-hit distances of ``B`` fans of rays sharing an origin each (one Open3D call).

        Args:
            origins: ``(B, 3)`` metres, map frame (e.g. sensor positions).
            directions: ``(B, R, 3)`` directions, map frame (distance unit: their length).

        Returns:
            ``(B, R)`` float32 distances in units of the direction lengths; ``inf`` = miss.
        """
        origins = np.asarray(origins, dtype=np.float64)
        directions = np.asarray(directions)
        if origins.ndim != 2 or origins.shape[1] != 3 or directions.ndim != 3 \
                or directions.shape[0] != len(origins) or directions.shape[2] != 3:
            raise InputError(f'cast_fans needs origins (B, 3) and directions (B, R, 3); got '
                             f'{origins.shape} and {directions.shape}')
        rays = np.empty(directions.shape[:2] + (6,), dtype=np.float32)
        rays[:, :, :3] = (origins - self.offset)[:, None, :]
        rays[:, :, 3:] = directions
        return self._scene.cast_rays(o3d.core.Tensor(rays))['t_hit'].numpy()

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance ``(N,)`` float32 (metres) of ``(N, 3)`` map-frame points to the
        closest surface (Open3D ``compute_distance``)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        q = o3d.core.Tensor((pts - self.offset).astype(np.float32))
        return self._scene.compute_distance(q).numpy()

    def closest_points(self, points: np.ndarray) -> np.ndarray:
        """The closest surface point ``(N, 3)`` float64 (map frame) of each of ``(N, 3)``
        map-frame points (Open3D ``compute_closest_points``)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        q = o3d.core.Tensor((pts - self.offset).astype(np.float32))
        out = self._scene.compute_closest_points(q)['points'].numpy()
        return out.astype(np.float64) + self.offset

    def cast_with_normals(self, origins: np.ndarray,
                          directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`cast`, also returning the ``(N, 3)`` float32 normal of the hit face
        (zeros for a miss)."""
        out = self._scene.cast_rays(self._rays(origins, directions))
        return out['t_hit'].numpy(), out['primitive_normals'].numpy()

    def list_intersections(self, origins: np.ndarray, directions: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every intersection of every ray (Open3D ``list_intersections``).

        Returns:
            ``ray_ids (H,)`` int64, ``t_hit (H,)`` float64 metres, ``face_ids (H,)`` int64,
            ordered by ray then (within a ray) by distance.
        """
        out = self._scene.list_intersections(self._rays(origins, directions))
        ray_ids = out['ray_ids'].numpy().astype(np.int64)
        t_hit = out['t_hit'].numpy().astype(np.float64)
        face_ids = out['primitive_ids'].numpy().astype(np.int64)
        order = np.lexsort((t_hit, ray_ids))
        return ray_ids[order], t_hit[order], face_ids[order]


def mesh_fingerprint(vertices: np.ndarray, faces: np.ndarray) -> str:
    """sha256 hex of a triangle mesh that depends on its geometry only.

    Each triangle is written as its three corners (float64 metres), rotated cyclically to start
    at its lexicographically smallest corner (the winding, i.e. the normal, is kept), and the
    triangles are sorted: the same surfaces give the same fingerprint whatever the order of
    vertices, faces or IFC elements in the file, and whether or not duplicate vertices were
    merged. Flipping a triangle changes it (normals are part of the map).
    """
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)] + 0.0
    # index of the smallest corner of each triangle (lexicographic on x, y, z)
    c0, c1, c2 = tri[:, 0], tri[:, 1], tri[:, 2]

    def less(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (a[:, 0] < b[:, 0]) | ((a[:, 0] == b[:, 0]) & (
            (a[:, 1] < b[:, 1]) | ((a[:, 1] == b[:, 1]) & (a[:, 2] < b[:, 2]))))

    first = np.where(less(c0, c1), np.where(less(c0, c2), 0, 2), np.where(less(c1, c2), 1, 2))
    order = (first[:, None] + np.arange(3)[None, :]) % 3
    canon = np.take_along_axis(tri, order[:, :, None], axis=1).reshape(-1, 9)
    canon = canon[np.lexsort(canon.T[::-1])]
    return hashlib.sha256(np.ascontiguousarray(canon).tobytes()).hexdigest()
