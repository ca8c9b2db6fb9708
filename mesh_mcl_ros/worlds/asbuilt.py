"""As-built variants: the building the robot meets on site differs from the map it carries.

:func:`as_built` changes a mesh at three levels (``none`` = identity, ``light``, ``heavy``):

* clutter on the floors: pallets with loads, crates, stacked boxes, scaffolding frames with a
  deck, people-sized cylinders;
* partitions: some of the world's light partition walls removed, free-standing panels added;
* doors: each door of the world is left open (no leaf, or a leaf swung against the wall) or
  closed (a thin panel in the gap); an IFC model's door leaves (held out of the map, see
  ``mesh.ifc``) are put back closed with the same probability, the others stay open.

Removing partitions and changing doors needs the layout that :func:`build_world` stores in
``mesh.metadata``; any other mesh (a file) gets clutter and added partitions only. Placement
works on the floor points of the mesh (:func:`mesh_mcl_ros.mesh.find_floors`, with the map's
``floors.*``; a mesh with no storey gets a WorldError), so it is the
same for every mesh: an item goes where its footprint grown by PASSAGE_M is free floor of one
storey with room above it, away from stairs, doors and shafts. Hence no item stands in a wall,
between two items or an item and a wall there is always PASSAGE_M of floor (a passage is never
closed), and stairs are never blocked. Doors that the layout marks critical are never closed.
Deterministic from ``seed``.
"""

from __future__ import annotations

from dataclasses import dataclass
import logging

import numpy as np
from scipy.spatial import cKDTree
import trimesh

from mesh_mcl_ros.config import FloorConfig
from mesh_mcl_ros.mesh import find_floors, MeshMap, storey_heights
from mesh_mcl_ros.mesh.ifc import DOOR_LEAVES_KEY, SPACES_KEY
from mesh_mcl_ros.worlds.elements import DOOR_HEIGHT_M
from mesh_mcl_ros.worlds.primitives import (
    box_mesh_arrays, LAYOUT_KEY, PARTS_KEY, WorldError)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AsBuiltLevel:
    """How much the site differs from the map."""

    #: Clutter items per 100 m^2 of free floor.
    clutter_per_100m2: float
    #: Share of the world's partition walls removed (at least ``min_removed`` when it has any).
    remove_fraction: float
    min_removed: int
    #: Free-standing partition panels added per storey.
    added_per_storey: int
    #: Probability a (non-critical) door is closed; an open one has a leaf with ``leaf_prob``.
    close_prob: float
    leaf_prob: float


LEVELS: dict[str, AsBuiltLevel | None] = {
    'none': None,
    'light': AsBuiltLevel(1.0, 0.15, 1, 1, 0.15, 0.5),
    'heavy': AsBuiltLevel(4.0, 0.35, 2, 3, 0.35, 0.7),
}

#: Free floor kept around every placed item (m): more than twice the robot clearance of
#: :mod:`mesh_mcl_ros.trajectories` (0.3 m), so the robot passes between items and walls.
PASSAGE_M = 0.8
#: Floor points within this height of a storey height belong to the storey (m); the others
#: (stairs, ramps, tops of things) are never used for placement.
STOREY_TOL_M = 0.05
#: No item within this horizontal distance of a stair or ramp point (m).
STAIR_CLEAR_M = 1.5
#: Items start this far below the floor surface (m): no face coplanar with the floor.
SINK_M = 0.01
#: Space left between an item's top and the surface above (m).
HEADROOM_M = 0.05
#: Footprints are tested for free floor at this sampling step (m).
FOOTPRINT_STEP_M = 0.05
#: Placement attempts per requested item.
ATTEMPTS_PER_ITEM = 30
#: Clutter item kinds and their shares.
CLUTTER_KINDS = {'pallet': 0.3, 'crate': 0.2, 'boxes': 0.15, 'scaffold': 0.1, 'person': 0.25}
#: Added partition panels: length range and thickness (m).
PANEL_LENGTH_M = (1.5, 3.0)
PANEL_THICKNESS_M = 0.1
#: Door leaves (m): thickness, and the gap left at the top of a closed leaf.
LEAF_THICKNESS_M = 0.04
LEAF_TOP_GAP_M = 0.01


def as_built(mesh: trimesh.Trimesh, level: str, seed: int,
             floors: FloorConfig | None = None) -> trimesh.Trimesh:
    """The as-built variant of ``mesh`` at ``level`` (see the module docstring).

    Args:
        mesh: a world from :func:`build_world` (full variant) or any building mesh in metres,
            z up (clutter and added partitions only).
        level: ``none`` (an identical copy), ``light`` or ``heavy``.
        seed: the same seed gives the same variant.
        floors: how the floors are found where clutter may stand (``floors.*``; None: the
            defaults) -- a mesh that needs other settings for its map needs them here too.

    Returns:
        A new mesh; ``metadata[LAYOUT_KEY]['as_built']`` lists what changed.

    Raises:
        WorldError: unknown level, or no storey in the mesh's floors.
    """
    if level not in LEVELS:
        raise WorldError(f'unknown as-built level "{level}"; use one of {", ".join(LEVELS)}')
    spec = LEVELS[level]
    if spec is None:
        return mesh.copy()
    rng = np.random.default_rng(seed)
    parts = [dict(p) for p in mesh.metadata.get(PARTS_KEY, [])]
    layout = dict(mesh.metadata.get(LAYOUT_KEY, {}))
    removed = _pick_removed(parts, spec, rng)
    keep = np.ones(len(mesh.faces), bool)
    for p in parts:
        if p.get('id') in removed:
            keep[p['faces'][0]:p['faces'][1]] = False
    base = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)[keep],
                           process=False)
    base.remove_unreferenced_vertices()
    kept_parts = _reindex(parts, removed)
    added: list[tuple[str, np.ndarray, np.ndarray]] = []
    doors = [d for d in layout.get('doors', []) if d.get('part_id') not in removed]
    closed = []
    for i, d in enumerate(doors):
        if not d.get('critical') and rng.random() < spec.close_prob:
            added.append(('door_closed', *_closed_leaf(d, layout)))
            closed.append(i)
    # IFC door leaves held out of the map (mesh.ifc: doors open) go back in closed
    leaves = list(mesh.metadata.get(DOOR_LEAVES_KEY, []))
    closed_leaves = []
    for k, leaf in enumerate(leaves):
        if rng.random() < spec.close_prob:
            added.append(('door_closed', np.asarray(leaf['vertices'], float),
                          np.asarray(leaf['faces'], np.int64)))
            closed_leaves.append(k)
    floor = _FloorRaster(base, layout, floors)
    for i, d in enumerate(doors):
        if i not in closed and rng.random() < spec.leaf_prob:
            leaf = _open_leaf(d, layout, floor, rng)
            if leaf is not None:
                added.append(('door_leaf', *leaf))
    n_panels = 0
    for s in range(len(floor.storeys)):
        for _ in range(spec.added_per_storey):
            item = _place(floor, rng, _panel_maker(rng), storey=s)
            if item is not None:
                added.append(('partition_added', *item))
                n_panels += 1
    n_clutter = int(round(spec.clutter_per_100m2 * floor.free_area_m2() / 100.0))
    kinds, shares = list(CLUTTER_KINDS), np.array(list(CLUTTER_KINDS.values()))
    placed = 0
    for _ in range(n_clutter):
        kind = kinds[rng.choice(len(kinds), p=shares / shares.sum())]
        item = _place(floor, rng, _CLUTTER_MAKERS[kind](rng))
        if item is not None:
            added.append((f'clutter_{kind}', *item))
            placed += 1
    out = _assemble(base, kept_parts, added)
    layout['doors'] = doors
    layout['as_built'] = {'level': level, 'seed': int(seed), 'removed_parts': sorted(removed),
                          'closed_doors': closed, 'closed_ifc_doors': closed_leaves,
                          'added_partitions': n_panels,
                          'clutter_items': placed, 'clutter_requested': n_clutter}
    out.metadata[LAYOUT_KEY] = layout
    if SPACES_KEY in mesh.metadata:
        out.metadata[SPACES_KEY] = mesh.metadata[SPACES_KEY]
    log.info('as-built %s: removed %d partitions, closed %d of %d doors, added %d panels, '
             '%d/%d clutter items', level, len(removed), len(closed) + len(closed_leaves),
             len(doors) + len(leaves), n_panels, placed, n_clutter)
    return out


# ---------------------------------------------------------------------- layout changes
def _pick_removed(parts: list[dict], spec: AsBuiltLevel, rng: np.random.Generator) -> set[int]:
    ids = [p['id'] for p in parts if p.get('kind') == 'partition' and 'id' in p]
    if not ids:
        return set()
    n = min(len(ids), max(spec.min_removed, int(round(spec.remove_fraction * len(ids)))))
    return {int(i) for i in rng.choice(ids, size=n, replace=False)}


def _reindex(parts: list[dict], removed: set[int]) -> list[dict]:
    out, start = [], 0
    for p in parts:
        if p.get('id') in removed:
            continue
        n = p['faces'][1] - p['faces'][0]
        out.append({**p, 'faces': [start, start + n]})
        start += n
    return out


def _door_z(d: dict, layout: dict) -> float:
    return float(d['level']) * float(layout.get('storey_pitch_m', 0.0))


def _closed_leaf(d: dict, layout: dict) -> tuple[np.ndarray, np.ndarray]:
    """A thin panel in the middle of the gap, floor (sunk) to just below the lintel."""
    x0, y0, x1, y1 = d['gap']
    z0 = _door_z(d, layout)
    if d['axis'] == 'x':
        yc = 0.5 * (y0 + y1)
        lo, hi = (x0, yc - LEAF_THICKNESS_M / 2), (x1, yc + LEAF_THICKNESS_M / 2)
    else:
        xc = 0.5 * (x0 + x1)
        lo, hi = (xc - LEAF_THICKNESS_M / 2, y0), (xc + LEAF_THICKNESS_M / 2, y1)
    return box_mesh_arrays(np.array([[*lo, z0 - SINK_M]]),
                           np.array([[*hi, z0 + DOOR_HEIGHT_M - LEAF_TOP_GAP_M]]))


def _open_leaf(d: dict, layout: dict, floor: '_FloorRaster',
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
    """A leaf swung 90 deg from a random jamb to a random side, if it stands on floor."""
    x0, y0, x1, y1 = d['gap']
    z0 = _door_z(d, layout)
    width = (x1 - x0) if d['axis'] == 'x' else (y1 - y0)
    hinge_hi, side = rng.random() < 0.5, 1.0 if rng.random() < 0.5 else -1.0
    if d['axis'] == 'x':
        u = x1 - LEAF_THICKNESS_M if hinge_hi else x0
        v = y1 if side > 0 else y0
        lo, hi = (u, min(v, v + side * width)), (u + LEAF_THICKNESS_M, max(v, v + side * width))
    else:
        u = y1 - LEAF_THICKNESS_M if hinge_hi else y0
        v = x1 if side > 0 else x0
        lo, hi = (min(v, v + side * width), u), (max(v, v + side * width), u + LEAF_THICKNESS_M)
    if not floor.claim_rect(np.array([lo, hi]), z0, DOOR_HEIGHT_M):
        return None
    return box_mesh_arrays(np.array([[*lo, z0 - SINK_M]]),
                           np.array([[*hi, z0 + DOOR_HEIGHT_M - LEAF_TOP_GAP_M]]))


# ---------------------------------------------------------------------- floor raster
class _FloorRaster:
    """Floor cells per storey on the floor grid of the mesh: ``floor`` (any storey floor) and
    ``free`` (floor where items may go: away from stairs and keep-outs, not yet occupied)."""

    def __init__(self, mesh: trimesh.Trimesh, layout: dict,
                 floors: FloorConfig | None = None) -> None:
        cfg = floors or FloorConfig()
        points, clearance = find_floors(MeshMap.from_trimesh(mesh), cfg)
        self.spacing = cfg.grid_spacing_m
        self.storeys = storey_heights(points[:, 2], cfg.storey_bin_m, cfg.storey_min_fraction)
        if len(self.storeys) == 0:   # e.g. one continuous ramp: no height holds a storey
            raise WorldError(
                f'no storey among the {len(points)} floor points (no {cfg.storey_bin_m} m '
                f'height bin holds floors.storey_min_fraction = {cfg.storey_min_fraction} of '
                'them): no as-built variant; use --as-built none (or train.clutter_variants=0)')
        dz = np.abs(points[:, 2][:, None] - self.storeys[None, :])
        storey = np.where(dz.min(axis=1) < STOREY_TOL_M, dz.argmin(axis=1), -1)
        on_storey = storey >= 0
        free = on_storey.copy()
        other = ~on_storey
        if other.any():   # stairs / ramps: keep clear around them on every storey they touch
            near = cKDTree(points[other, :2]).query(points[:, :2],
                                                    distance_upper_bound=STAIR_CLEAR_M)[0]
            free &= ~np.isfinite(near)
        self.origin = points[:, :2].min(axis=0)      # floor points lie on the grid
        idx = self._index(points[:, :2])
        self.shape = idx.max(axis=0) + 1
        n = len(self.storeys)
        self.floor = np.zeros((n, *self.shape), bool)
        self.free = np.zeros((n, *self.shape), bool)
        self.clear = np.zeros((n, *self.shape))
        self.z = np.zeros((n, *self.shape))
        s, ix, iy = storey[on_storey], idx[on_storey, 0], idx[on_storey, 1]
        self.floor[s, ix, iy] = True
        self.clear[s, ix, iy] = clearance[on_storey]
        self.z[s, ix, iy] = points[on_storey, 2]
        self.free[storey[free], idx[free, 0], idx[free, 1]] = True
        pitch = float(layout.get('storey_pitch_m', 0.0))
        for k in layout.get('keepouts', []):
            ks = self.storey_of(k['level'] * pitch)
            if ks is None:
                continue
            lo = np.maximum(np.ceil((np.array(k['rect'][:2]) - self.origin)
                                    / self.spacing).astype(np.int64), 0)
            hi = np.floor((np.array(k['rect'][2:]) - self.origin) / self.spacing).astype(np.int64)
            if (hi < lo).any():
                continue
            self.free[ks, lo[0]:hi[0] + 1, lo[1]:hi[1] + 1] = False
        self._candidates = [np.flatnonzero(f) for f in self.free]

    def _index(self, xy: np.ndarray) -> np.ndarray:
        return np.round((np.asarray(xy) - self.origin) / self.spacing).astype(np.int64)

    def free_area_m2(self) -> float:
        return float(self.free.sum()) * self.spacing ** 2

    def _cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        idx = self._index(xy)
        if (idx < 0).any() or (idx >= self.shape).any():
            return None
        return idx[:, 0], idx[:, 1]

    def height_at(self, s: int, xy: np.ndarray) -> float:
        """Floor height (m) of storey ``s`` at the cell holding ``xy (2,)``."""
        ix, iy = self._index(np.asarray(xy)[None])[0]
        return float(self.z[s, ix, iy])

    def storey_of(self, z: float) -> int | None:
        d = np.abs(self.storeys - z)
        return int(d.argmin()) if len(d) and d.min() < STOREY_TOL_M else None

    def claim_rect(self, corners: np.ndarray, z: float, height: float) -> bool:
        """Claim the axis-aligned rectangle ``corners (2, 2)`` when it is floor of the storey
        at ``z`` (keep-outs allowed: a door leaf stands next to its door) with ``height`` of
        room above; it is then occupied."""
        s = self.storey_of(z)
        if s is None:
            return False
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        u = np.arange(lo[0], hi[0] + 1e-9, FOOTPRINT_STEP_M)
        v = np.arange(lo[1], hi[1] + 1e-9, FOOTPRINT_STEP_M)
        xy = np.stack(np.meshgrid(np.r_[u, hi[0]], np.r_[v, hi[1]], indexing='ij'),
                      axis=-1).reshape(-1, 2)
        if not self._ok(s, xy, height, self.floor):
            return False
        self.free[s][self._cells(xy)] = False
        return True

    def _ok(self, s: int, xy: np.ndarray, height: float, mask: np.ndarray) -> bool:
        cells = self._cells(xy)
        if cells is None:
            return False
        return bool(mask[s][cells].all()
                    and (self.clear[s][cells] >= height + HEADROOM_M).all())

    def try_occupy(self, s: int, center: np.ndarray, yaw: float, half: np.ndarray,
                   height: float) -> bool:
        """Claim the footprint (``half`` extents (2,), rotated by ``yaw``) if it, grown by
        PASSAGE_M, is free; mark the footprint itself occupied."""
        grown = _rect_samples(center, yaw, half + PASSAGE_M)
        if not self._ok(s, grown, height, self.free):
            return False
        cells = self._cells(_rect_samples(center, yaw, half + self.spacing / 2))
        if cells is not None:
            self.free[s][cells] = False
        return True

    def random_cell(self, rng: np.random.Generator,
                    storey: int | None = None) -> tuple[int, np.ndarray] | None:
        """A random cell that was free when the raster was made (``try_occupy`` rejects it if
        it has been taken since): storey index and (x, y) centre."""
        sizes = np.array([len(c) for c in self._candidates])
        if storey is not None:
            sizes = np.where(np.arange(len(sizes)) == storey, sizes, 0)
        if sizes.sum() == 0:
            return None
        s = int(rng.choice(len(sizes), p=sizes / sizes.sum()))
        flat = self._candidates[s][rng.integers(sizes[s])]
        ix, iy = np.unravel_index(flat, self.free.shape[1:])
        return s, self.origin + self.spacing * np.array([ix, iy], float)


def _rect_samples(center: np.ndarray, yaw: float, half: np.ndarray) -> np.ndarray:
    u = np.arange(-half[0], half[0] + 1e-9, FOOTPRINT_STEP_M)
    v = np.arange(-half[1], half[1] + 1e-9, FOOTPRINT_STEP_M)
    local = np.stack(np.meshgrid(np.r_[u, half[0]], np.r_[v, half[1]], indexing='ij'),
                     axis=-1).reshape(-1, 2)
    c, s = np.cos(yaw), np.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + center


# ---------------------------------------------------------------------- items
@dataclass
class _Item:
    """Geometry in a local frame (z = 0 on the floor) and its footprint half extents."""

    vertices: np.ndarray
    faces: np.ndarray
    half: np.ndarray
    height: float
    #: None: any yaw; else yaw is drawn from these values (radians).
    yaws: tuple[float, ...] | None = None


def _place(floor: _FloorRaster, rng: np.random.Generator, item: _Item,
           storey: int | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    for _ in range(ATTEMPTS_PER_ITEM):
        cell = floor.random_cell(rng, storey)
        if cell is None:
            return None
        s, center = cell
        center = center + rng.uniform(-0.5, 0.5, 2) * floor.spacing
        yaw = float(rng.uniform(-np.pi, np.pi)) if item.yaws is None else \
            float(item.yaws[rng.integers(len(item.yaws))])
        if floor.try_occupy(s, center, yaw, item.half, item.height):
            c, sn = np.cos(yaw), np.sin(yaw)
            rot = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
            v = item.vertices @ rot.T + np.array([*center, floor.height_at(s, center) - SINK_M])
            return v, item.faces
    return None


def _boxes(lo: list, hi: list) -> tuple[np.ndarray, np.ndarray]:
    return box_mesh_arrays(np.array(lo, float), np.array(hi, float))


def _pallet(rng: np.random.Generator) -> _Item:
    """EUR pallet (1.2 x 0.8 x 0.144 m) with a load box sunk 1 cm into it."""
    h = float(rng.uniform(0.3, 1.3))
    v, f = _boxes([[-0.6, -0.4, 0.0], [-0.55, -0.35, 0.134]],
                  [[0.6, 0.4, 0.144 + SINK_M], [0.55, 0.35, 0.144 + SINK_M + h]])
    return _Item(v, f, np.array([0.6, 0.4]), 0.144 + SINK_M + h)


def _crate(rng: np.random.Generator) -> _Item:
    a, b, h = rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.6), float(rng.uniform(0.4, 1.2))
    v, f = _boxes([[-a, -b, 0.0]], [[a, b, h + SINK_M]])
    return _Item(v, f, np.array([a, b]), h + SINK_M)


def _stacked_boxes(rng: np.random.Generator) -> _Item:
    """Two or three cartons stacked, each shifted a little and sunk 1 cm into the one below."""
    lo, hi, z, half = [], [], 0.0, np.zeros(2)
    for _ in range(int(rng.integers(2, 4))):
        a, b, h = rng.uniform(0.2, 0.4), rng.uniform(0.2, 0.4), rng.uniform(0.25, 0.5)
        off = rng.uniform(-0.05, 0.05, 2)
        lo.append([off[0] - a, off[1] - b, z])
        hi.append([off[0] + a, off[1] + b, z + h + SINK_M])
        half = np.maximum(half, np.abs(off) + [a, b])
        z += h
    v, f = _boxes(lo, hi)
    return _Item(v, f, half, z + SINK_M)


def _scaffold(rng: np.random.Generator) -> _Item:
    """A mobile scaffold tower: four posts, rails at 1 m, a deck at 2 m (2.5 x 0.75 m)."""
    a, b, p = 1.25, 0.375, 0.025
    lo, hi = [], []
    for sx in (-1, 1):
        for sy in (-1, 1):
            lo.append([sx * (a - p) - p, sy * (b - p) - p, 0.0])
            hi.append([sx * (a - p) + p, sy * (b - p) + p, 2.05])
    for sy in (-1, 1):
        lo.append([-a, sy * (b - p) - p, 0.975])
        hi.append([a, sy * (b - p) + p, 1.025])
    lo.append([-a, -b, 1.96])
    hi.append([a, b, 2.0])
    v, f = _boxes(lo, hi)
    return _Item(v, f, np.array([a, b]), 2.05, yaws=(0.0, np.pi / 2))


def _person(rng: np.random.Generator) -> _Item:
    r, h = float(rng.uniform(0.2, 0.3)), float(rng.uniform(1.6, 1.9))
    cyl = trimesh.creation.cylinder(radius=r, height=h, sections=16)
    v = np.asarray(cyl.vertices) + np.array([0.0, 0.0, h / 2])
    return _Item(v, np.asarray(cyl.faces, np.int64), np.array([r, r]), h)


_CLUTTER_MAKERS = {'pallet': _pallet, 'crate': _crate, 'boxes': _stacked_boxes,
                   'scaffold': _scaffold, 'person': _person}


def _panel_maker(rng: np.random.Generator) -> _Item:
    """A free-standing partition panel, axis-aligned, 2.0 m tall (site hoarding)."""
    length = float(rng.uniform(*PANEL_LENGTH_M))
    h = 2.0
    v, f = _boxes([[-length / 2, -PANEL_THICKNESS_M / 2, 0.0]],
                  [[length / 2, PANEL_THICKNESS_M / 2, h + SINK_M]])
    return _Item(v, f, np.array([length / 2, PANEL_THICKNESS_M / 2]), h + SINK_M,
                 yaws=(0.0, np.pi / 2))


# ---------------------------------------------------------------------- output
def _assemble(base: trimesh.Trimesh, parts: list[dict],
              added: list[tuple[str, np.ndarray, np.ndarray]]) -> trimesh.Trimesh:
    verts, faces = [np.asarray(base.vertices)], [np.asarray(base.faces, np.int64)]
    n_v, n_f = len(base.vertices), len(base.faces)
    parts = list(parts)
    next_id = 1 + max([p.get('id', -1) for p in parts], default=-1)
    for kind, v, f in added:
        verts.append(v)
        faces.append(f + n_v)
        parts.append({'kind': kind, 'id': next_id, 'faces': [n_f, n_f + len(f)]})
        next_id += 1
        n_v += len(v)
        n_f += len(f)
    out = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
    out.metadata[PARTS_KEY] = parts
    return out
