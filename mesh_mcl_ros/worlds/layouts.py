"""The four benchmark buildings, modelled on the paper's datasets (Sec. IV, "Datasets").

Each builder takes a seeded generator: the topology (rooms, doors, stairs) is fixed, the seed
moves doors, pillars and niches by a few decimetres. Navigable volumes (measured with
:func:`mesh_mcl_ros.mesh.navigable_volume`, free space floor -> ceiling in 1 m voxels) land within
a few percent of the paper's figures; ``test/test_worlds.py`` keeps them within +-15 %.

* ``hall`` - Hilti 2022 exp06: one storey, one large open area with pillars and few partitions.
* ``apartment`` - GrandTour CON-3: two storeys of small rooms off a corridor, one stair.
* ``stairwell`` - three bare storeys around a U-stair wrapped round an elevator shaft; the same
  rooms on every floor, strongly self-similar: only the doors (cut a few decimetres apart from
  floor to floor) and a niche tell the storeys apart.
* ``site`` - Aesch: three storeys, an open ground floor and two upper floors with near-identical
  apartment layouts, two stair cores and an elevator.
"""

from __future__ import annotations

import numpy as np
import trimesh

from mesh_mcl_ros.worlds.elements import (
    Plan, SLAB_LIP_M, STAIR_EYE_M, STAIR_LANDING_M, STAIR_RISERS, STAIR_RUN_M, STAIR_WIDTH_M,
    WALL_THICKNESS_M)
from mesh_mcl_ros.worlds.primitives import Rect

#: Seeded jitter of door centres, pillars and niches (m).
JITTER_M = 0.3

#: Stair footprint: length along the flights and width across both of them (m).
STAIR_LENGTH_M = (STAIR_RISERS // 2 - 1) * STAIR_RUN_M + STAIR_LANDING_M
STAIR_SPAN_M = 2 * STAIR_WIDTH_M + STAIR_EYE_M


def _shell(plan: Plan, rect: Rect, holes: dict[int, list[Rect]]) -> None:
    """Slabs for floors 0..storeys (the last one is the roof) over ``rect`` grown by half a
    wall and the lip, and the four exterior walls of every storey on ``rect``'s edges."""
    t = WALL_THICKNESS_M / 2 + SLAB_LIP_M
    x0, y0, x1, y1 = rect
    for level in range(plan.storeys + 1):
        plan.slab((x0 - t, y0 - t, x1 + t, y1 + t), level, holes.get(level, []))
    for level in range(plan.storeys):
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
        for a, b in zip(corners[:-1], corners[1:]):
            plan.wall(a, b, level)


def _jit(rng: np.random.Generator, scale: float = JITTER_M) -> float:
    return float(rng.uniform(-scale, scale))


def _rooms_row(plan: Plan, level: int, x_edges: list[float], y_wall: float, y_far: float,
               rng: np.random.Generator, door_frac: float = 0.5) -> None:
    """A row of rooms between the corridor wall ``y = y_wall`` and ``y_far``, split by
    partitions at the inner ``x_edges``; one door per room in the corridor wall."""
    doors = []
    for a, b in zip(x_edges[:-1], x_edges[1:]):
        doors.append(a + door_frac * (b - a) - x_edges[0] + _jit(rng))
    plan.wall((x_edges[0], y_wall), (x_edges[-1], y_wall), level, doors, kind='partition')
    for x in x_edges[1:-1]:
        plan.wall((x, y_wall), (x, y_far), level, kind='partition')


# ---------------------------------------------------------------------- hall (Hilti)
def build_hall(rng: np.random.Generator) -> trimesh.Trimesh:
    """One storey, 24 m x 17 m: an open hall with two rows of pillars, a partitioned office,
    a storage room, a free-standing partition and a niche."""
    plan = Plan('hall', storeys=1)
    _shell(plan, (0.0, 0.0, 24.0, 17.0), {})
    for y in (5.5, 11.5):
        for x in (5.0, 10.0, 15.0):
            plan.pillar(x + _jit(rng), y + _jit(rng), 0, size=0.5)
    plan.pillar(21.0 + _jit(rng), 6.0 + _jit(rng), 0, size=0.7)
    # site office in the north-east corner, storage room in the south-west
    plan.wall((18.0, 17.0), (18.0, 11.5), 0, [2.5 + _jit(rng)], kind='partition')
    plan.wall((18.0, 11.5), (24.0, 11.5), 0, [3.0 + _jit(rng)], kind='partition')
    plan.wall((0.0, 4.5), (4.0, 4.5), 0, [2.0 + _jit(rng)], kind='partition')
    plan.wall((4.0, 4.5), (4.0, 0.0), 0, kind='partition')
    plan.wall((9.0 + _jit(rng), 8.5), (14.0, 8.5), 0, kind='partition')
    plan.niche((8.0, 16.875 - 0.5, 13.0, 16.875), 0, center=2.5 + _jit(rng), width=1.5)
    return plan.build()


# ---------------------------------------------------------------------- apartment (CON-3)
def build_apartment(rng: np.random.Generator) -> trimesh.Trimesh:
    """Two storeys, 18.5 m x 13.5 m: rooms on both sides of a corridor, a stair hall at the
    west end with a U-stair; the upper floor's rooms are split differently."""
    plan = Plan('apartment', storeys=2)
    rect = (0.0, 0.0, 18.5, 13.5)
    t = WALL_THICKNESS_M / 2
    origin = (t, rect[3] - t - STAIR_LENGTH_M)
    foot = (origin[0], origin[1], origin[0] + STAIR_SPAN_M, origin[1] + STAIR_LENGTH_M)
    _shell(plan, rect, {1: [foot]})
    plan.stair(origin, 0, '+y', turn='right')
    x_encl = foot[2] + t
    for level in (0, 1):
        plan.wall((x_encl, origin[1]), (x_encl, rect[3]), level)     # stair enclosure
        plan.wall((4.5, 7.5), (4.5, 13.5), level, kind='partition')  # stair hall | rooms
    # ground floor: 4 rooms south, 2 north
    _rooms_row(plan, 0, [0.0, 4.5, 9.0, 13.5, 18.5], 6.0, 0.0, rng)
    _rooms_row(plan, 0, [4.5, 11.0, 18.5], 7.5, 13.5, rng)
    plan.niche((11.1, 13.375 - 0.4, 18.4, 13.375), 0, center=3.0 + _jit(rng), width=1.2)
    # upper floor: 3 rooms south, 3 north, a pillar in a room
    _rooms_row(plan, 1, [0.0, 6.0, 12.0, 18.5], 6.0, 0.0, rng, door_frac=0.35)
    _rooms_row(plan, 1, [4.5, 9.0, 13.5, 18.5], 7.5, 13.5, rng)
    plan.pillar(8.5 + _jit(rng), 3.0 + _jit(rng), 1, size=0.35)
    plan.niche((0.125, 1.0, 0.525, 5.0), 1, center=2.0 + _jit(rng), width=1.5)
    return plan.build()


# ---------------------------------------------------------------------- stairwell
def build_stairwell(rng: np.random.Generator) -> trimesh.Trimesh:
    """Three bare storeys, 20 m x 16 m: a lobby around a U-stair whose eye holds an elevator
    shaft, rooms to the west, east and south, the same on every floor.

    Each floor's doors get their own jitter (``JITTER_M``) and a niche moves along the south
    wall. Until December 2026 every floor had the same doors: scans at the same (x, y, yaw) on
    two storeys were then identical for the median pose (noise-free, 0 % of the rays more than
    0.2 m apart; 7-9 % of poses with more than 5 % of the rays apart), the storey unobservable
    from almost everywhere -- a harder world than the paper's real stairwell, where the same
    method reaches 0.73. With per-floor doors the median pose has 2-3 % of its rays apart (30-35 %
    of poses more than 5 %; the apartment's two storeys: 50 %, 97 %). Issue 13 note."""
    plan = Plan('stairwell', storeys=3)
    rect = (0.0, 0.0, 20.0, 16.0)
    t = WALL_THICKNESS_M / 2
    shaft_w = 2.4
    span = 2 * STAIR_WIDTH_M + shaft_w
    origin = (10.0 - span / 2, rect[3] - t - STAIR_LENGTH_M)
    foot = (origin[0], origin[1], origin[0] + span, origin[1] + STAIR_LENGTH_M)
    shaft = (origin[0] + STAIR_WIDTH_M, origin[1],
             origin[0] + STAIR_WIDTH_M + shaft_w, foot[3] - STAIR_LANDING_M)
    _shell(plan, rect, {0: [shaft], 1: [foot], 2: [foot], 3: [shaft]})
    plan.shaft(shaft)
    plan.stair(origin, 0, '+y', turn='right', guard_top=False, eye=shaft_w)
    plan.stair(origin, 1, '+y', turn='right', guard_top=True, eye=shaft_w)
    niche_x = [float(rng.uniform(1.0, 3.0)) for _ in range(plan.storeys)]
    for level in range(plan.storeys):
        plan.wall((foot[0] - t, origin[1]), (foot[0] - t, rect[3]), level)
        plan.wall((foot[2] + t, origin[1]), (foot[2] + t, rect[3]), level)
        for x in (5.0, 15.0):
            plan.wall((x, 7.5), (x, rect[3]), level, [2.0 + _jit(rng), 6.0 + _jit(rng)],
                      kind='partition')
        plan.wall((0.0, 11.5), (5.0, 11.5), level, kind='partition')
        plan.wall((15.0, 11.5), (20.0, 11.5), level, kind='partition')
        _rooms_row(plan, level, [0.0, 5.0, 10.0, 15.0, 20.0], 7.5, 0.0, rng)
        plan.niche((niche_x[level] + 0.2, 0.125, niche_x[level] + 2.2, 0.525), level,
                   center=1.0, width=1.0)
    return plan.build()


# ---------------------------------------------------------------------- site (Aesch)
def _unit(plan: Plan, level: int, x0: float, x1: float, y_corr: float, y_ext: float,
          rng: np.random.Generator) -> None:
    """One apartment unit between the corridor wall ``y_corr`` and the facade ``y_ext``: a
    hall along the corridor wall and three rooms behind it, one door each."""
    sgn = 1.0 if y_ext > y_corr else -1.0
    y_hall = y_corr + sgn * 2.5
    w = x1 - x0
    plan.wall((x0, y_corr), (x1, y_corr), level, [w / 2 + _jit(rng)], kind='partition')
    plan.wall((x0, y_hall), (x1, y_hall), level,
              [0.2 * w + _jit(rng), 0.55 * w + _jit(rng), 0.85 * w + _jit(rng, 0.1)],
              kind='partition')
    for x in (x0 + 0.4 * w, x0 + 0.7 * w):
        plan.wall((x, y_hall), (x, y_ext), level, kind='partition')


def build_site(rng: np.random.Generator) -> trimesh.Trimesh:
    """Three storeys, 38 m x 29 m: an open ground floor (pillar grid, site office, store)
    and two apartment floors with near-identical layouts off a central corridor; a stair core
    at each end of the north facade, an elevator shaft beside the west one.

    The two apartment floors have the same walls; their doors are cut a few decimetres apart
    (until December 2026 they were the same too, and scans at the same x, y, yaw on floors 1
    and 2 were identical for the median pose). Now the median pose has 1.7 % of its rays apart
    and 19 % of the poses more than 5 % (``mesh-mcl inspect site``): still the most alike pair
    of storeys of the four worlds, as Aesch is the paper's most self-similar dataset."""
    plan = Plan('site', storeys=3)
    rect = (0.0, 0.0, 38.0, 29.0)
    t = WALL_THICKNESS_M / 2
    y_st = rect[3] - t - STAIR_LENGTH_M
    west = (t, y_st)
    east = (rect[2] - t - STAIR_SPAN_M, y_st)
    feet = [(o[0], o[1], o[0] + STAIR_SPAN_M, o[1] + STAIR_LENGTH_M) for o in (west, east)]
    x_wall_w = feet[0][2] + t
    x_wall_e = feet[1][0] - t
    shaft = (x_wall_w + t, rect[3] - t - 2.4, x_wall_w + t + 2.4, rect[3] - t)
    _shell(plan, rect, {0: [shaft], 1: [*feet, shaft], 2: [*feet, shaft], 3: [shaft]})
    plan.shaft(shaft)
    for o in (west, east):
        plan.stair(o, 0, '+y', turn='right', guard_top=False)
        plan.stair(o, 1, '+y', turn='right', guard_top=True)
    for level in range(plan.storeys):
        plan.wall((x_wall_w, y_st), (x_wall_w, rect[3]), level)
        plan.wall((x_wall_e, y_st), (x_wall_e, rect[3]), level)
    # ground floor: open plan
    for x in (7.5, 15.0, 22.5, 30.0):
        for y in (7.5, 15.0, 22.0):
            plan.pillar(x + _jit(rng, 0.15), y + _jit(rng, 0.15), 0, size=0.5)
    plan.wall((28.5, 0.0), (28.5, 6.0), 0, kind='partition')
    plan.wall((28.5, 6.0), (38.0, 6.0), 0, [2.5 + _jit(rng), 7.0 + _jit(rng)], kind='partition')
    plan.wall((33.0, 0.0), (33.0, 6.0), 0, [3.0 + _jit(rng)], kind='partition')
    plan.wall((0.0, 5.0), (6.0, 5.0), 0, [4.0 + _jit(rng)], kind='partition')
    plan.wall((6.0, 5.0), (6.0, 0.0), 0, kind='partition')
    plan.wall((13.0 + _jit(rng), 11.0), (19.0, 11.0), 0, kind='partition')
    plan.niche((12.0, 0.125, 17.0, 0.525), 0, center=2.5 + _jit(rng), width=1.5)
    # floors 1 and 2: the same units (the same walls); each floor's doors are cut a few
    # decimetres apart (their own generator), and floor 2 has one more partition and a pillar
    unit_seed = int(rng.integers(1 << 31))
    corridor = (12.5, 15.0)
    south = (0.0, 9.5, 19.0, 28.5, 38.0)
    north = (6.0, 14.5, 23.5, 32.0)
    for level in (1, 2):
        urng = np.random.default_rng([unit_seed, level])
        for x0, x1 in zip(south[:-1], south[1:]):
            _unit(plan, level, x0, x1, corridor[0], 0.0, urng)
        for x0, x1 in zip(north[:-1], north[1:]):
            _unit(plan, level, x0, x1, corridor[1], rect[3], urng)
        for x in north:
            plan.wall((x, corridor[1]), (x, rect[3]), level, kind='partition')
        for x in south[1:-1]:
            plan.wall((x, corridor[0]), (x, 0.0), level, kind='partition')
    plan.wall((2.0, 2.5), (2.0, 0.0), 2, kind='partition')
    plan.pillar(31.0 + _jit(rng), 13.75, 2, size=0.3)
    return plan.build()
