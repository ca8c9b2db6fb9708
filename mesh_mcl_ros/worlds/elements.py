"""Building elements made of boxes: slabs with openings, walls with doors, U-shaped stairs with
real steps and a landing, elevator shafts, pillars, niches, balustrades.

Dimensions follow common residential / site practice (documented constants below). A
:class:`Plan` collects the geometry (a :class:`~mesh_mcl_ros.worlds.primitives.MeshBuilder`) and
the layout facts that :func:`mesh_mcl_ros.worlds.as_built` needs: doors, stairs and keep-out
areas (no clutter there). All coordinates are metres in the map frame, z up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from mesh_mcl_ros.worlds.primitives import MeshBuilder, Rect, rect_minus_holes, WorldError

#: Slab thickness of every floor / ceiling / roof (m); the brief asks for 0.2-0.3 m.
SLAB_THICKNESS_M = 0.25
#: Clear height floor top -> ceiling underside (m); inside the 2-10 m floor rule of the paper.
CLEAR_HEIGHT_M = 2.75
#: Storey pitch (m): floor top to floor top.
STOREY_PITCH_M = CLEAR_HEIGHT_M + SLAB_THICKNESS_M
#: The slabs project this far beyond the facade (m). Layouts put every wall face on a 25 mm
#: module; the floor grid of :func:`mesh_mcl_ros.mesh.floor_grid` starts half a cell inside the
#: mesh bounds, so this lip puts every grid line 12.5 mm from the nearest wall face (no vertical
#: line grazes a wall). Too narrow to hold a grid point itself.
SLAB_LIP_M = 0.0125
#: Wall thicknesses (m): load-bearing / exterior and light partitions. Both exceed the 0.1 m
#: floor grid, so every wall contains at least one grid column (no floor point inside a wall).
WALL_THICKNESS_M = 0.25
PARTITION_THICKNESS_M = 0.15
#: Door openings (m).
DOOR_WIDTH_M = 0.9
DOOR_HEIGHT_M = 2.1
#: Stairs: risers per storey (rise = pitch / risers = 0.1667 m), run per tread (m), flight width,
#: landing depth, gap between the two flights (stair eye), thickness of a step block (m).
STAIR_RISERS = 18
STAIR_RUN_M = 0.28
STAIR_WIDTH_M = 1.1
STAIR_LANDING_M = 1.2
STAIR_EYE_M = 0.2
STEP_THICKNESS_M = 0.2
#: Balustrade at a slab edge that drops into a stair opening (m).
BALUSTRADE_HEIGHT_M = 1.0
BALUSTRADE_THICKNESS_M = 0.05
#: Elements standing on a slab start this far inside it (m), and full-height ones stop this far
#: below the ceiling (m). So no face of the mesh is coplanar with an overlapping one (a wall
#: bottom on a slab top): Open3D's ``list_intersections`` may report only one of two
#: coincident hits. Along a vertical line through a wall the surface after the slab top is
#: then always the wall's top, which is how floor extraction tells "inside a solid" apart.
#: The 1 cm gap under the ceiling is below any LiDAR's resolution at room distances.
EMBED_M = 0.02
TOP_GAP_M = 0.01
#: Elevator shafts: pit depth below the ground floor and overrun above the roof (m). Together
#: they make the closed shaft taller than the 10 m floor-rule limit, so its inside is no floor.
SHAFT_PIT_M = 1.4
SHAFT_OVERRUN_M = 1.2
SHAFT_WALL_M = 0.2
SHAFT_MIN_INSIDE_M = 10.5
#: Space kept free of clutter in front of a stair's entry and around a door gap (m).
STAIR_APPROACH_M = 1.5
DOOR_APPROACH_M = 0.8

DIRECTIONS = {'+x': (1.0, 0.0), '-x': (-1.0, 0.0), '+y': (0.0, 1.0), '-y': (0.0, -1.0)}


def storey_z(level: int) -> float:
    """Floor-top height of storey ``level`` (m); the ground floor top is z = 0."""
    return level * STOREY_PITCH_M


@dataclass
class Plan:
    """Geometry plus the layout facts of one world."""

    name: str
    storeys: int
    builder: MeshBuilder = field(default_factory=MeshBuilder)
    doors: list[dict] = field(default_factory=list)
    stairs: list[dict] = field(default_factory=list)
    keepouts: list[dict] = field(default_factory=list)

    # ------------------------------------------------------------------ slabs
    def slab(self, outer: Rect, level: int, holes: list[Rect] = (), kind: str = 'slab') -> None:
        """Slab whose top is the floor of storey ``level`` (level == storeys: the roof); its
        underside is the ceiling of the storey below. ``holes`` are openings (stairs, shafts)."""
        z_top = storey_z(level)
        p = self.builder.part(kind, level=level)
        for x0, y0, x1, y1 in rect_minus_holes(outer, list(holes)):
            self.builder.add_box(p, (x0, y0, z_top - SLAB_THICKNESS_M), (x1, y1, z_top))

    def keepout(self, rect: Rect, level: int) -> None:
        self.keepouts.append({'rect': list(rect), 'level': level})

    # ------------------------------------------------------------------ walls
    def wall(self, p0: tuple[float, float], p1: tuple[float, float], level: int,
             doors: list[float] = (), kind: str = 'wall', thickness: float | None = None,
             critical_doors: bool = False, height: float | None = None) -> None:
        """Axis-aligned wall on the centre line ``p0``-``p1`` of storey ``level``, full clear
        height, ends extended by half the thickness so corners close. ``doors`` are the door
        centres as distances from ``p0`` (m); each becomes a gap (jambs + lintel above
        DOOR_HEIGHT_M). ``kind='partition'`` marks a light wall that as_built may remove.
        ``critical_doors``: as_built never closes these (they lead to stairs)."""
        t = thickness or (PARTITION_THICKNESS_M if kind == 'partition' else WALL_THICKNESS_M)
        h = height or CLEAR_HEIGHT_M
        (xa, ya), (xb, yb) = p0, p1
        if xa != xb and ya != yb:
            raise WorldError(f'wall {p0}-{p1} is not axis-aligned')
        along_x = ya == yb
        start, end = (xa, xb) if along_x else (ya, yb)
        sign = 1.0 if end >= start else -1.0
        length = abs(end - start)
        z0 = storey_z(level)
        e = EMBED_M
        top = z0 + h - (TOP_GAP_M if h >= CLEAR_HEIGHT_M else 0.0)
        gaps = []
        for c in sorted(doors):
            if not DOOR_WIDTH_M / 2 <= c <= length - DOOR_WIDTH_M / 2:
                raise WorldError(f'door at {c} m does not fit in wall {p0}-{p1}')
            gaps.append((c - DOOR_WIDTH_M / 2, c + DOOR_WIDTH_M / 2))
        part = self.builder.part(kind, level=level)
        # solid pieces between the gaps (along-wall coordinate s, from p0), lintels over gaps
        cuts = [-t / 2] + [g for gap in gaps for g in gap] + [length + t / 2]
        pieces = [(cuts[i], cuts[i + 1], z0 - e, top) for i in range(0, len(cuts), 2)]
        pieces += [(g0, g1, z0 + DOOR_HEIGHT_M, top) for g0, g1 in gaps if h > DOOR_HEIGHT_M]
        for s0, s1, za, zb in pieces:
            u0, u1 = start + sign * s0, start + sign * s1
            if along_x:
                self.builder.add_box(part, (u0, ya - t / 2, za), (u1, ya + t / 2, zb))
            else:
                self.builder.add_box(part, (xa - t / 2, u0, za), (xa + t / 2, u1, zb))
        for g0, g1 in gaps:
            u0, u1 = sorted((start + sign * g0, start + sign * g1))
            gap = (u0, ya - t / 2, u1, ya + t / 2) if along_x else (xa - t / 2, u0, xa + t / 2, u1)
            self.doors.append({'gap': list(gap), 'level': level, 'axis': 'x' if along_x else 'y',
                               'critical': bool(critical_doors), 'wall_kind': kind,
                               'part_id': part.info['id']})
            a = DOOR_APPROACH_M
            near = (gap[0], gap[1] - a, gap[2], gap[3] + a) if along_x else \
                (gap[0] - a, gap[1], gap[2] + a, gap[3])
            self.keepout(near, level)

    def pillar(self, x: float, y: float, level: int, size: float = 0.4,
               height: float | None = None) -> None:
        """Square column centred at (x, y), floor to ceiling (or ``height``)."""
        self.block((x - size / 2, y - size / 2, x + size / 2, y + size / 2), level, 'pillar',
                   height)

    def block(self, rect: Rect, level: int, kind: str = 'pillar',
              height: float | None = None) -> None:
        """Solid block on ``rect``, floor to ceiling (or ``height``): pillars, wall furrings."""
        x0, y0, x1, y1 = rect
        z0 = storey_z(level)
        top = z0 + height if height else z0 + CLEAR_HEIGHT_M - TOP_GAP_M
        self.builder.box(kind, (x0, y0, z0 - EMBED_M), (x1, y1, top), level=level)

    def niche(self, strip: Rect, level: int, center: float, width: float = 1.0) -> None:
        """A recess in a wall: ``strip`` is a rectangle lying against a wall face (its short
        side is the niche depth); it is filled floor to ceiling except for an opening of
        ``width`` centred ``center`` metres from the strip's start along its long side."""
        x0, y0, x1, y1 = strip
        along_x = (x1 - x0) >= (y1 - y0)
        s0, s1 = (x0, x1) if along_x else (y0, y1)
        a, b = s0 + center - width / 2, s0 + center + width / 2
        if not s0 < a < b < s1:
            raise WorldError(f'niche opening at {center} m does not fit in strip {strip}')
        for u0, u1 in ((s0, a), (b, s1)):
            r = (u0, y0, u1, y1) if along_x else (x0, u0, x1, u1)
            self.block(r, level, kind='niche')

    def balustrade(self, rect: Rect, level: int) -> None:
        """Low guard wall on ``rect`` at a slab edge (BALUSTRADE_HEIGHT_M tall)."""
        x0, y0, x1, y1 = rect
        z0 = storey_z(level)
        self.builder.box('balustrade', (x0, y0, z0 - EMBED_M),
                         (x1, y1, z0 + BALUSTRADE_HEIGHT_M), level=level)

    # ------------------------------------------------------------------ stairs
    def stair(self, origin: tuple[float, float], level: int, direction: str,
              turn: str = 'left', guard_top: bool = True, eye: float = STAIR_EYE_M) -> Rect:
        """U-shaped (dog-leg) stair from storey ``level`` to ``level + 1``.

        Flight 1 starts at ``origin`` and climbs along ``direction`` ('+x', '-x', '+y', '-y')
        for half the risers to a landing; flight 2 turns 180 deg to the ``turn`` side and climbs
        back to the upper floor, arriving next to ``origin``. Each tread is a block
        ``STEP_THICKNESS_M`` thick (the underside of a concrete flight, so the space under the
        high steps stays a floor; the first block sinks into the slab, as the rise is smaller
        than the block). Returns the footprint ``(x0, y0, x1, y1)``: the slab above
        needs this opening; clutter keeps out of it and of STAIR_APPROACH_M in front.
        ``guard_top``: put a balustrade on the upper floor along the edge that drops into
        flight 1 (leave it off when another stair continues upward from ``origin``). ``eye``:
        gap between the flights (m); a wide eye can hold an elevator shaft.
        """
        if direction not in DIRECTIONS:
            raise WorldError(f'stair direction must be one of {sorted(DIRECTIONS)}')
        du = np.array(DIRECTIONS[direction])
        dv = np.array([-du[1], du[0]]) * (1.0 if turn == 'left' else -1.0)
        o = np.asarray(origin, float)
        z0 = storey_z(level)
        rise = STOREY_PITCH_M / STAIR_RISERS
        half = STAIR_RISERS // 2
        treads = half - 1
        flight_len = treads * STAIR_RUN_M
        w = STAIR_WIDTH_M
        part = self.builder.part('stair', level=level)

        def add(u0: float, u1: float, v0: float, v1: float, za: float, zb: float) -> None:
            c = [o + du * u + dv * v for u in (u0, u1) for v in (v0, v1)]
            c = np.array(c)
            self.builder.add_box(part, (*c.min(0), za), (*c.max(0), zb))

        for k in range(1, treads + 1):            # flight 1: treads 1..half-1
            top = z0 + k * rise
            add((k - 1) * STAIR_RUN_M, k * STAIR_RUN_M, 0.0, w, top - STEP_THICKNESS_M, top)
        landing_top = z0 + half * rise
        add(flight_len, flight_len + STAIR_LANDING_M, 0.0, 2 * w + eye,
            landing_top - STEP_THICKNESS_M, landing_top)
        for k in range(half + 1, STAIR_RISERS):   # flight 2: treads back toward the origin
            top = z0 + k * rise
            j = k - half                          # 1 next to the landing
            u1 = flight_len - (j - 1) * STAIR_RUN_M
            add(u1 - STAIR_RUN_M, u1, w + eye, 2 * w + eye, top - STEP_THICKNESS_M, top)
        corners = np.array([o + du * u + dv * v for u in (0.0, flight_len + STAIR_LANDING_M)
                            for v in (0.0, 2 * w + eye)])
        lo, hi = corners.min(0), corners.max(0)
        foot = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        entry = o - du * STAIR_APPROACH_M
        app = np.array([entry, entry + dv * (2 * w + eye), o, o + dv * (2 * w + eye)])
        approach = (*app.min(0), *app.max(0))
        if guard_top:      # along flight 1 and a narrow eye (a wide eye holds a shaft)
            gw = w + (eye if eye <= STAIR_EYE_M else 0.0)
            g = np.array([o, o - du * BALUSTRADE_THICKNESS_M, o + dv * gw,
                          o - du * BALUSTRADE_THICKNESS_M + dv * gw])
            self.balustrade((*g.min(0), *g.max(0)), level + 1)
        self.stairs.append({'footprint': list(foot), 'level': level,
                            'approach': [float(a) for a in approach]})
        self.keepout(foot, level)
        self.keepout(foot, level + 1)
        self.keepout(approach, level)
        self.keepout(approach, level + 1)
        return foot

    # ------------------------------------------------------------------ shafts
    def shaft(self, rect: Rect) -> Rect:
        """Closed elevator shaft (four walls, pit floor, cap) through every storey. Returns the
        outer rectangle, which every slab must leave open. The pit and the overrun make the
        inside at least SHAFT_MIN_INSIDE_M tall, so no floor is found inside."""
        x0, y0, x1, y1 = rect
        t = SHAFT_WALL_M
        zb = -SLAB_THICKNESS_M - SHAFT_PIT_M
        zt = max(storey_z(self.storeys) + SHAFT_OVERRUN_M, zb + SHAFT_MIN_INSIDE_M)
        p = self.builder.part('shaft')
        add = self.builder.add_box
        add(p, (x0, y0, zb - t), (x1, y1, zb))             # pit floor
        add(p, (x0, y0, zt), (x1, y1, zt + t))             # cap
        e = EMBED_M     # walls overlap the pit floor and the cap
        add(p, (x0, y0, zb - e), (x1, y0 + t, zt + e))
        add(p, (x0, y1 - t, zb - e), (x1, y1, zt + e))
        add(p, (x0, y0 + t, zb - e), (x0 + t, y1 - t, zt + e))
        add(p, (x1 - t, y0 + t, zb - e), (x1, y1 - t, zt + e))
        for level in range(self.storeys):
            self.keepout((x0 - 1.0, y0 - 1.0, x1 + 1.0, y1 + 1.0), level)
        return rect

    # ------------------------------------------------------------------ output
    def build(self, extra: dict | None = None) -> trimesh.Trimesh:
        """The mesh; its metadata holds the parts and the layout facts."""
        layout = {'name': self.name, 'storeys': self.storeys, 'doors': self.doors,
                  'stairs': self.stairs, 'keepouts': self.keepouts,
                  'storey_pitch_m': STOREY_PITCH_M, 'clear_height_m': CLEAR_HEIGHT_M}
        layout.update(extra or {})
        return self.builder.build(layout)
