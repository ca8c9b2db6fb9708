"""Geometry primitives of the procedural worlds: axis-aligned boxes, tagged by building part.

A world is a list of boxes (``lo``, ``hi`` corners, metres) concatenated into one triangle mesh
(12 triangles per box, outward winding, no vertex merging). Watertight booleans are not needed:
the ray caster only sees surfaces, and the floor rule of the paper (Sec. III-A: the next
intersection above a hit is 2-10 m away) works on overlapping solids as long as every horizontal
face is where a real surface is. Every box carries a ``kind`` tag (``slab``, ``wall``,
``partition``, ``door``, ``stair``, ``shaft``, ``pillar``, ``clutter`` ...) and the mesh records
which faces belong to which part in ``mesh.metadata['mesh_mcl_parts']``, so that
:func:`mesh_mcl_ros.worlds.as_built` can remove a partition or close a door.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from mesh_mcl_ros.errors import MeshMclError

#: No box may be thinner than this along any axis (m); thinner ones are skipped, because their
#: triangles would be (nearly) degenerate.
MIN_EXTENT_M = 1e-3

#: Unit-cube corners and the 12 outward-facing triangles over them (counter-clockwise seen from
#: outside).
_CUBE_CORNERS = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], float)
_CUBE_FACES = np.array([
    [0, 2, 3], [0, 3, 1],   # z = 0 (normal -z)
    [4, 5, 7], [4, 7, 6],   # z = 1 (+z)
    [0, 1, 5], [0, 5, 4],   # y = 0 (-y)
    [2, 6, 7], [2, 7, 3],   # y = 1 (+y)
    [0, 4, 6], [0, 6, 2],   # x = 0 (-x)
    [1, 3, 7], [1, 7, 5],   # x = 1 (+x)
], np.int64)

#: Metadata keys on meshes built here.
PARTS_KEY = 'mesh_mcl_parts'
LAYOUT_KEY = 'mesh_mcl_layout'


class WorldError(MeshMclError, ValueError):
    """A world name, layout or as-built level is invalid."""


#: An axis-aligned rectangle in the (x, y) plane: ``(x0, y0, x1, y1)``, metres, x0 < x1.
Rect = tuple[float, float, float, float]


@dataclass
class Part:
    """A named group of boxes (one wall, one door leaf, one flight of stairs ...)."""

    kind: str
    boxes: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    #: Free-form facts as_built needs (door gap rectangle, which storey ...), JSON-able.
    info: dict = field(default_factory=dict)


def box_mesh_arrays(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(8B, 3)`` and faces ``(12B, 3)`` of ``B`` boxes with corners ``lo``, ``hi``
    ``(B, 3)`` metres (``lo < hi``)."""
    lo = np.atleast_2d(np.asarray(lo, float))
    hi = np.atleast_2d(np.asarray(hi, float))
    verts = lo[:, None, :] + _CUBE_CORNERS[None] * (hi - lo)[:, None, :]
    faces = _CUBE_FACES[None] + 8 * np.arange(len(lo))[:, None, None]
    return verts.reshape(-1, 3), faces.reshape(-1, 3)


def rect_minus_holes(outer: Rect, holes: list[Rect]) -> list[Rect]:
    """Cover ``outer`` minus the union of ``holes`` with non-overlapping rectangles.

    The plane is cut at every hole edge; cells outside all holes are merged along x into strips.
    """
    x0, y0, x1, y1 = outer
    clipped = [(max(h[0], x0), max(h[1], y0), min(h[2], x1), min(h[3], y1)) for h in holes]
    clipped = [h for h in clipped if h[2] - h[0] > MIN_EXTENT_M and h[3] - h[1] > MIN_EXTENT_M]
    xs = sorted({x0, x1, *[h[0] for h in clipped], *[h[2] for h in clipped]})
    ys = sorted({y0, y1, *[h[1] for h in clipped], *[h[3] for h in clipped]})
    out: list[Rect] = []
    for ya, yb in zip(ys[:-1], ys[1:]):
        start = None
        for xa, xb in zip(xs[:-1], xs[1:]):
            cx, cy = 0.5 * (xa + xb), 0.5 * (ya + yb)
            free = not any(h[0] < cx < h[2] and h[1] < cy < h[3] for h in clipped)
            if free and start is None:
                start = xa
            if not free and start is not None:
                out.append((start, ya, xa, yb))
                start = None
        if start is not None:
            out.append((start, ya, xs[-1], yb))
    return out


class MeshBuilder:
    """Collects tagged parts and concatenates them into one :class:`trimesh.Trimesh`."""

    def __init__(self) -> None:
        self.parts: list[Part] = []

    def part(self, kind: str, **info) -> Part:
        """Start a new part; add boxes to it with :meth:`add_box`. Its ``info['id']`` is its
        index among all parts started."""
        p = Part(kind, info={'id': len(self.parts), **info})
        self.parts.append(p)
        return p

    @staticmethod
    def add_box(part: Part, lo: tuple[float, float, float] | np.ndarray,
                hi: tuple[float, float, float] | np.ndarray) -> None:
        """Add the box ``lo``-``hi`` (metres) to ``part``; corners are sorted, slivers dropped."""
        a, b = np.asarray(lo, float), np.asarray(hi, float)
        lo_, hi_ = np.minimum(a, b), np.maximum(a, b)
        if np.all(hi_ - lo_ > MIN_EXTENT_M):
            part.boxes.append((lo_, hi_))

    def box(self, kind: str, lo, hi, **info) -> Part:
        """One-box part."""
        p = self.part(kind, **info)
        self.add_box(p, lo, hi)
        return p

    def build(self, layout: dict | None = None) -> trimesh.Trimesh:
        """Concatenate every part into one mesh; ``metadata`` records the face range of each
        part (``PARTS_KEY``) and the layout facts (``LAYOUT_KEY``)."""
        verts, faces, parts_meta = [], [], []
        n_faces = 0
        for p in self.parts:
            if not p.boxes:
                continue
            lo = np.array([b[0] for b in p.boxes])
            hi = np.array([b[1] for b in p.boxes])
            v, f = box_mesh_arrays(lo, hi)
            offset = sum(len(x) for x in verts)
            verts.append(v)
            faces.append(f + offset)
            parts_meta.append({'kind': p.kind, 'faces': [n_faces, n_faces + len(f)], **p.info})
            n_faces += len(f)
        if not verts:
            raise WorldError('the world has no geometry; every part was empty')
        mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
        mesh.metadata[PARTS_KEY] = parts_meta
        mesh.metadata[LAYOUT_KEY] = dict(layout or {})
        return mesh
