"""Continuous walks through a building, the odometry a robot would report along them, and TUM
trajectory files.

:func:`generate_walk` walks room to room through doors and up and down stairs:

1. **Navigation graph** (:class:`NavGraph`) over the floor points of the building: 8-connected
   grid neighbours whose heights differ by at most MAX_STEP_M (stair risers pass, drops do
   not), minus every edge that a ray cast at EDGE_CHECK_HEIGHTS_M above the floor finds blocked
   (door panels, railings, thin posts). Nodes closer than ROBOT_RADIUS_M to a missing
   neighbour (wall, drop, obstacle) are eroded away, edge costs grow near walls so paths keep
   to the middle of corridors and doors.
2. **Goals**: successive random goals in the largest connected component, on another storey
   with probability STOREY_CHANGE_PROB, at least MIN_GOAL_DIST_M away otherwise, in open
   floor (GOAL_CLEARANCE_M of free space) -- in a building that names its rooms (an IFC
   model's ``IfcSpace``), in a room not yet visited --, joined by shortest paths
   (``scipy.sparse.csgraph.dijkstra``). Where the next path turns back, the robot walks a
   small loop (TURN_RADIUS_M) at the goal instead of reversing on the spot.
3. **Smoothing**: the path is resampled every DENSE_STEP_M and Gaussian-smoothed
   (SMOOTH_SIGMA_M, steps become a ramp on stairs); wherever the smoothed path would cut
   through geometry or leave the floor the smoothing is reduced locally, down to the raw path.
4. **Timing**: a speed per leg drawn from ``speed_range`` (blended over SPEED_BLEND_M between
   legs), poses sampled at ``rate_hz``. The sensor is ``height_m`` above the floor (default
   ``poses.height_mean_m``), level, its yaw along the direction of motion, smoothed over
   YAW_SMOOTH_S.

Consecutive poses are joined by straight segments in the tests; use ``rate_hz`` >= 5 so that
such chords stay close to the smooth path (at 1 m/s and 1 Hz a chord cuts a corner by up to
decimetres).

:func:`odometry_with_drift` turns a trajectory into what an odometry source reports: poses in an
``odom`` frame that starts at the first pose, built from the true increments with noise added
to each: per axis a translation error of std ``trans_drift * sqrt(d)`` and a yaw error of std
``yaw_drift * sqrt(d)`` for an increment of length ``d`` metres. Errors therefore grow as a
random walk in distance travelled (std ``trans_drift * sqrt(D)`` after ``D`` metres, whatever
the sampling rate) and standing still adds none, as with legged-inertial odometry.
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.ndimage import gaussian_filter1d
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from mesh_mcl_ros.config import PoseConfig
from mesh_mcl_ros.errors import InputError
from mesh_mcl_ros.geometry import make_pose, quat_from_yaw
from mesh_mcl_ros.mesh import Building, MeshMap

log = logging.getLogger(__name__)

#: Largest height difference between neighbouring floor cells the robot steps over (m); stair
#: risers of the worlds are 0.17 m.
MAX_STEP_M = 0.25
#: Neighbours two cells apart with no floor between them (within MAX_STEP_M of either) are
#: joined too when nothing blocks the way: a person or a legged robot steps over a gap of up to
#: two grid cells (a stair standing off the slab edge, the FZK-Haus's 0.1 m). Walls between
#: rooms leave such gaps as well; the ray check at EDGE_CHECK_HEIGHTS_M removes those.
GAP_OFFSETS = ((2, 0), (0, 2), (2, 2), (2, -2))
#: Heights above the floor at which graph edges and smoothed paths are ray-checked (m).
EDGE_CHECK_HEIGHTS_M = (0.5, 1.0)
#: Edges whose ends differ less than this in height are level (m; floor heights carry float32
#: noise).
LEVEL_TOL_M = 1e-4
#: Half-width of the robot (m): nodes closer than this to a wall or drop are not walkable.
ROBOT_RADIUS_M = 0.3
#: ... except on stairs (a node with an edge to a neighbour at another height, and the
#: nodes within ROBOT_RADIUS_M of one: the landings), where the tread itself is enough:
#: winding and spiral stairs (the FZK-Haus's) have treads narrower than 2 x ROBOT_RADIUS_M,
#: and a legged robot or a person with a handheld scanner takes them.
STAIR_RADIUS_M = 0.0
#: Below this clearance an edge costs more, up to (1 + CLEARANCE_PENALTY) x its length.
PREFERRED_CLEARANCE_M = 0.6
CLEARANCE_PENALTY = 2.0
#: Goals lie in open floor with this much free space around them (m) ...
GOAL_CLEARANCE_M = 1.0
#: ... at least this far from the previous goal on the same storey (m) ...
MIN_GOAL_DIST_M = 5.0
#: ... and on another storey with this probability (when there is one).
STOREY_CHANGE_PROB = 0.5
#: A path that leaves a goal turning by more than this (deg) starts with a loop of this radius.
TURN_LOOP_DEG = 100.0
TURN_RADIUS_M = 0.35
#: Direction of a path at its start / end is measured over this length (m).
HEADING_BASE_M = 1.0
#: Dense path resolution and Gaussian smoothing (m of path length).
DENSE_STEP_M = 0.05
SMOOTH_SIGMA_M = 0.4
#: Smoothing is halved around a conflict at most this many times, then dropped.
SMOOTH_RETRIES = 4
#: Speed changes between legs are blended over this path length (m).
SPEED_BLEND_M = 2.0
#: Std-dev of the Gaussian smoothing of the yaw in time (s).
YAW_SMOOTH_S = 0.3
#: Default odometry drift: m / sqrt(m) per axis and rad / sqrt(m).
TRANS_DRIFT = 0.02
YAW_DRIFT = 0.005


@dataclass
class Trajectory:
    """Timed poses.

    Attributes:
        stamps: ``(T,)`` float64 seconds.
        poses: ``(T, 7)`` float64 ``[x, y, z, qx, qy, qz, qw]`` (sensor poses in the map frame
            for a walk, base poses in the odom frame for odometry).
    """

    stamps: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        self.stamps = np.asarray(self.stamps, dtype=np.float64)
        self.poses = np.asarray(self.poses, dtype=np.float64)
        if self.stamps.ndim != 1 or self.poses.shape != (len(self.stamps), 7):
            raise InputError(f'a trajectory needs stamps (T,) and poses (T, 7); got '
                             f'{self.stamps.shape} and {self.poses.shape}')
        if not (np.isfinite(self.stamps).all() and np.isfinite(self.poses).all()):
            raise InputError('trajectory stamps and poses must be finite')

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def positions(self) -> np.ndarray:
        """``(T, 3)`` positions, metres."""
        return self.poses[:, :3]


# ---------------------------------------------------------------------- navigation graph
class NavGraph:
    """Walkable floor cells of a building and the edges between them.

    Attributes:
        points: ``(M, 3)`` the building's walk floor (``Building.walk_points``), metres.
        walkable: ``(M,)`` bool, at least ROBOT_RADIUS_M from walls and drops (on stairs:
            STAIR_RADIUS_M).
        clearance_m: ``(M,)`` float64 free floor around each node (Chebyshev, capped at
            GOAL_CLEARANCE_M), metres.
        graph: ``(M, M)`` CSR matrix of edge lengths (weighted by clearance) between walkable
            nodes.
        labels: ``(M,)`` connected component of each node; ``-1`` for non-walkable ones.
        main: indices of the largest component.
        storey: ``(M,)`` index into ``storey_heights`` of the nearest storey.
    """

    def __init__(self, building: Building) -> None:
        pts = np.asarray(getattr(building, 'walk_points', building.floor_points),
                         dtype=np.float64)
        self.points = pts
        self.mesh_map: MeshMap = building.mesh_map
        self.spacing = _grid_spacing(pts)
        i, j = self._neighbour_pairs(pts)
        ok = ~edges_blocked(self.mesh_map, pts, i, j, self.spacing)
        i, j = i[ok], j[ok]
        n = len(pts)
        adj = sparse.coo_matrix((np.ones(2 * len(i)), (np.r_[i, j], np.r_[j, i])),
                                shape=(n, n)).tocsr()
        self.clearance_m = self._clearance(adj)
        # steps over a one-cell gap (a stair standing off the slab edge): extra edges, not
        # neighbours for the erosion above
        gi, gj = self._neighbour_pairs(pts, GAP_OFFSETS)
        if len(gi):
            clear = ~segments_blocked(self.mesh_map, pts[gi], pts[gj])
            i, j = np.r_[i, gi[clear]], np.r_[j, gj[clear]]
        stair = np.zeros(n, bool)
        step = np.abs(pts[i, 2] - pts[j, 2]) > LEVEL_TOL_M
        stair[i[step]] = True
        stair[j[step]] = True
        # the landings too: a stair that arrives next to a slab edge or a railing
        for _ in range(int(np.ceil(ROBOT_RADIUS_M / self.spacing - 1e-9))):
            stair = stair | (adj @ stair.astype(np.float64) > 0)
        self.walkable = self.clearance_m >= np.where(stair, STAIR_RADIUS_M,
                                                     ROBOT_RADIUS_M) - 1e-9
        both = self.walkable[i] & self.walkable[j]
        i, j = i[both], j[both]
        length = np.linalg.norm(pts[i] - pts[j], axis=1)
        c = np.minimum(self.clearance_m[i], self.clearance_m[j])
        cost = length * (1.0 + CLEARANCE_PENALTY
                         * np.clip(1.0 - c / PREFERRED_CLEARANCE_M, 0.0, None))
        self.graph = sparse.coo_matrix((np.r_[cost, cost], (np.r_[i, j], np.r_[j, i])),
                                       shape=(n, n)).tocsr()
        _, labels = connected_components(self.graph, directed=False)
        labels = np.where(self.walkable, labels, -1)
        counts = np.bincount(labels[labels >= 0])
        self.labels = labels
        self.main = np.flatnonzero(labels == counts.argmax()) if len(counts) else \
            np.empty(0, np.int64)
        rooms = getattr(building, 'walk_rooms', None)
        #: ``(M,)`` room of each node (IFC models), or None.
        self.room = None if rooms is None or len(rooms) != n else np.asarray(rooms)
        heights = building.floor_heights()
        self.storey_heights = heights if len(heights) else np.array([pts[:, 2].min()])
        self.storey = np.abs(pts[:, 2][:, None] - self.storey_heights[None]).argmin(axis=1)
        tree_pts = pts[self.walkable] * np.array([1.0, 1.0, self.spacing / MAX_STEP_M])
        self._walkable_tree = cKDTree(tree_pts)
        log.info('navigation graph: %d floor points, %d walkable, %d edges, main component %d',
                 n, int(self.walkable.sum()), len(i), len(self.main))

    @classmethod
    def from_building(cls, building: Building) -> NavGraph:
        return cls(building)

    def _neighbour_pairs(self, pts: np.ndarray, offsets=((1, 0), (0, 1), (1, 1), (1, -1))
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Pairs of nodes ``offsets`` grid cells apart in (x, y) whose heights differ by at
        most MAX_STEP_M (8-neighbours by default): columns are hashed on the grid, neighbour
        columns found by binary search."""
        idx = np.round((pts[:, :2] - pts[:, :2].min(axis=0)) / self.spacing).astype(np.int64)
        ny = int(idx[:, 1].max()) + 5
        key = (idx[:, 0] + 2) * ny + idx[:, 1] + 2
        order = np.lexsort((pts[:, 2], key))
        key_sorted = key[order]
        per_column = int(np.bincount(np.unique(key, return_inverse=True)[1]).max())
        out_i, out_j = [], []
        for dx, dy in offsets:
            target = key + dx * ny + dy
            lo = np.searchsorted(key_sorted, target, side='left')
            hi = np.searchsorted(key_sorted, target, side='right')
            for m in range(per_column):
                has = lo + m < hi
                a = np.flatnonzero(has)
                b = order[lo[has] + m]
                near = np.abs(pts[b, 2] - pts[a, 2]) <= MAX_STEP_M
                a, b = a[near], b[near]
                if max(abs(dx), abs(dy)) == 2:   # a gap pair: nothing to stand on between
                    mid = key[a] + (dx // 2) * ny + dy // 2
                    m_lo = np.searchsorted(key_sorted, mid, side='left')
                    m_hi = np.searchsorted(key_sorted, mid, side='right')
                    free = np.ones(len(a), bool)
                    for q in range(per_column):
                        inside = m_lo + q < m_hi
                        c = order[np.minimum(m_lo + q, len(order) - 1)]
                        close = inside & ((np.abs(pts[c, 2] - pts[a, 2]) <= MAX_STEP_M)
                                          | (np.abs(pts[c, 2] - pts[b, 2]) <= MAX_STEP_M))
                        free &= ~close
                    a, b = a[free], b[free]
                out_i.append(a)
                out_j.append(b)
        return np.concatenate(out_i), np.concatenate(out_j)

    def _clearance(self, adj: sparse.csr_matrix) -> np.ndarray:
        """Chebyshev distance to the nearest node missing one of its 8 edges, by erosion."""
        levels = int(np.ceil(GOAL_CLEARANCE_M / self.spacing - 1e-9))
        bad = np.asarray(adj.sum(axis=1)).ravel() < 8
        level = np.where(bad, 0, levels).astype(np.float64)
        for k in range(1, levels + 1):
            bad = bad | (adj @ bad.astype(np.float64) > 0)
            level[bad & (level == levels)] = k
        return np.minimum(level, levels) * self.spacing

    def on_floor(self, positions: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: a walkable node lies within one grid cell (x, y) and MAX_STEP_M (z)
        of each position ``(N, 3)``."""
        q = np.asarray(positions, float) * np.array([1.0, 1.0, self.spacing / MAX_STEP_M])
        d, _ = self._walkable_tree.query(q, p=np.inf,
                                         distance_upper_bound=self.spacing * 1.01)
        return np.isfinite(d)

    def path(self, source: int, targets: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """Shortest paths from node ``source`` to each of ``targets``: the costs ``(K,)`` and
        the node sequences (empty where unreachable)."""
        dist, pred = dijkstra(self.graph, indices=int(source), return_predecessors=True)
        out = []
        for t in np.asarray(targets):
            if not np.isfinite(dist[t]):
                out.append(np.empty(0, np.int64))
                continue
            seq = [int(t)]
            while seq[-1] != source:
                seq.append(int(pred[seq[-1]]))
            out.append(np.array(seq[::-1], np.int64))
        return dist[np.asarray(targets)], out


def _grid_spacing(pts: np.ndarray) -> float:
    """Spacing of the floor grid: the commonest gap between distinct x values (m)."""
    gaps = np.diff(np.unique(np.round(pts[:, 0], 6)))
    if len(gaps) == 0:
        raise InputError('a navigation graph needs floor points in more than one grid column')
    return float(np.median(gaps))


def edges_blocked(mesh_map: MeshMap, pts: np.ndarray, i: np.ndarray, j: np.ndarray,
                  spacing: float, heights: tuple[float, ...] = EDGE_CHECK_HEIGHTS_M
                  ) -> np.ndarray:
    """Like :func:`segments_blocked` for grid edges ``pts[i] -> pts[j]``, with far fewer rays:
    level edges along one grid line form runs, and one ray per run (restarted after each hit)
    decides all of its edges. Sloped edges (stairs) get one ray each."""
    a, b = pts[i], pts[j]
    step = np.round((b[:, :2] - a[:, :2]) / spacing).astype(np.int64)
    flip = (step[:, 0] < 0) | ((step[:, 0] == 0) & (step[:, 1] < 0))
    i, j = np.where(flip, j, i), np.where(flip, i, j)
    step[flip] *= -1
    level = np.abs(pts[j, 2] - pts[i, 2]) < LEVEL_TOL_M
    blocked = np.zeros(len(i), bool)
    sloped = np.flatnonzero(~level)
    blocked[sloped] = segments_blocked(mesh_map, pts[i[sloped]], pts[j[sloped]], heights)
    for d in ((1, 0), (0, 1), (1, 1), (1, -1)):
        sel = np.flatnonzero(level & (step[:, 0] == d[0]) & (step[:, 1] == d[1]))
        if len(sel):
            blocked[sel] = _runs_blocked(mesh_map, pts, i[sel], j[sel], heights)
    return blocked


def _runs_blocked(mesh_map: MeshMap, pts: np.ndarray, i: np.ndarray, j: np.ndarray,
                  heights: tuple[float, ...]) -> np.ndarray:
    """Edges ``i -> j`` that all have one direction and no slope: chain them into runs (one
    grid line, no gap) and cast along each run from its first undecided edge until every edge
    is clear (before the hit) or blocked (holding the hit)."""
    n = len(pts)
    succ = np.full(n, -1)
    succ[i] = j
    edge_of = np.full(n, -1)                      # the edge leaving each node
    edge_of[i] = np.arange(len(i))
    has_pred = np.zeros(n, bool)
    has_pred[j] = True
    # walk all runs at once; ``chain`` lists edges run by run, in order along each run
    node = i[~has_pred[i]]
    run = np.arange(len(node))
    chain_edge, chain_run = [], []
    while len(node):
        e = edge_of[node]
        chain_edge.append(e)
        chain_run.append(run)
        node = succ[node]
        keep = edge_of[node] >= 0
        node, run = node[keep], run[keep]
    chain_edge = np.concatenate(chain_edge)
    chain_run = np.concatenate(chain_run)
    order = np.argsort(chain_run, kind='stable')  # stable: keeps the order along each run
    chain_edge = chain_edge[order]
    run_len = np.bincount(chain_run)
    run_first = np.r_[0, np.cumsum(run_len)[:-1]]
    step = np.linalg.norm(pts[j[chain_edge[run_first]]] - pts[i[chain_edge[run_first]]],
                          axis=1)
    blocked = np.zeros(len(i), bool)
    for h in heights:
        cursor = np.zeros(len(run_len), np.int64)
        active = np.arange(len(run_len))
        while len(active):
            lead = chain_edge[run_first[active] + cursor[active]]
            a = pts[i[lead]]
            unit = (pts[j[lead]] - a) / step[active][:, None]
            t = mesh_map.cast(a + np.array([0.0, 0.0, h]), unit).astype(np.float64)
            remaining = run_len[active] - cursor[active]
            n_clear = np.minimum(np.floor(t / step[active]), remaining).astype(np.int64)
            hit = n_clear < remaining
            blocked[chain_edge[run_first[active[hit]] + cursor[active[hit]] + n_clear[hit]]] = True
            cursor[active] += n_clear + 1
            active = active[cursor[active] < run_len[active]]
    return blocked


def segments_blocked(mesh_map: MeshMap, a: np.ndarray, b: np.ndarray,
                     heights: tuple[float, ...] = EDGE_CHECK_HEIGHTS_M) -> np.ndarray:
    """``(N,)`` bool: the segment from floor point ``a (N, 3)`` to ``b`` raised by any of
    ``heights`` (m) hits the mesh (one ray per segment and height, Open3D)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    d = b - a
    length = np.linalg.norm(d, axis=1)
    unit = d / np.maximum(length, 1e-12)[:, None]
    blocked = np.zeros(len(a), bool)
    for h in heights:
        t = mesh_map.cast(a + np.array([0.0, 0.0, h]), unit)
        blocked |= t < length
    return blocked & (length > 0)


# ---------------------------------------------------------------------- walks
def generate_walk(building: Building, duration_s: float, rate_hz: float,
                  rng: np.random.Generator, speed_range: tuple[float, float] = (0.3, 1.0),
                  height_m: float | None = None, graph: NavGraph | None = None) -> Trajectory:
    """A continuous walk through ``building`` (see the module docstring).

    Args:
        building: the building (floor points and ray-casting map).
        duration_s: length of the walk, seconds.
        rate_hz: pose rate, Hz (>= 5 recommended).
        rng: random generator (goals, speeds).
        speed_range: walking speeds (min, max), m/s.
        height_m: sensor height above the floor, m; default ``poses.height_mean_m`` of the
            building's pose sampler.
        graph: a :class:`NavGraph` of ``building`` to reuse (it is built otherwise).

    Returns:
        :class:`Trajectory` with stamps ``0, 1/rate_hz, ...`` and sensor poses in the map frame.

    Raises:
        InputError: non-positive duration / rate, a bad speed range, or a building with no
            walkable floor.
    """
    if duration_s <= 0 or rate_hz <= 0:
        raise InputError('generate_walk needs duration_s > 0 and rate_hz > 0')
    v_lo, v_hi = float(speed_range[0]), float(speed_range[1])
    if not 0 < v_lo <= v_hi:
        raise InputError(f'speed_range must be 0 < min <= max; got {speed_range}')
    if height_m is None:
        cfg = getattr(building.sampler, 'cfg', None)
        height_m = cfg.height_mean_m if cfg is not None else PoseConfig().height_mean_m
    graph = graph or NavGraph(building)
    if len(graph.main) < 2:
        raise InputError('the building has no walkable floor large enough for a walk; check '
                         'the mesh has doors at least 0.9 m wide and ceilings above 2 m')
    # smoothing shortens the path a little: plan 10 % more than the fastest walk needs
    legs, speeds = _plan_legs(graph, 1.1 * duration_s * v_hi + 2 * SPEED_BLEND_M, v_lo, v_hi,
                              rng)
    path, leg_of = _dense_path(legs)
    path = _smooth_safely(graph, path)
    # + 1e-9: a duration of (n - 1) / rate gives n poses despite rounding
    stamps = np.arange(int(np.floor(duration_s * rate_hz + 1e-9)) + 1) / rate_hz
    return _timed_poses(path, speeds[leg_of], stamps, height_m)


def _plan_legs(graph: NavGraph, length_m: float, v_lo: float, v_hi: float,
               rng: np.random.Generator) -> tuple[list[np.ndarray], np.ndarray]:
    """Polylines ``(n_i, 3)`` of the legs (floor points) until their total length reaches
    ``length_m``, and a speed per leg."""
    pts = graph.points
    main = graph.main
    goal_level = min(GOAL_CLEARANCE_M, float(graph.clearance_m[main].max()))
    goals = main[graph.clearance_m[main] >= goal_level - 1e-9]
    if len(goals) < 2:
        goals = main
    current = int(goals[rng.integers(len(goals))])
    legs, total, heading = [], 0.0, None
    visited: set[int] = set()
    with tqdm(total=round(length_m), desc='walk', unit='m', disable=length_m < 500) as bar:
        while total < length_m:
            target = _pick_goal(graph, goals, current, rng, visited)
            _, (seq,) = graph.path(current, np.array([target]))
            if len(seq) < 2:
                goals = goals[goals != target]
                continue
            leg = pts[seq]
            if heading is not None and goal_level >= GOAL_CLEARANCE_M - 1e-9:
                leg = _turn_loop(leg, heading)
            legs.append(leg)
            if graph.room is not None:
                visited |= {int(r) for r in graph.room[seq] if r >= 0}
            step = float(np.sum(np.linalg.norm(np.diff(leg, axis=0), axis=1)))
            total += step
            bar.update(round(step))
            heading = -_direction(leg[::-1])      # arrival direction at the goal
            current = int(seq[-1])
    return legs, rng.uniform(v_lo, v_hi, size=len(legs))


def _pick_goal(graph: NavGraph, goals: np.ndarray, current: int,
               rng: np.random.Generator, visited: set[int] | None = None) -> int:
    if graph.room is not None:
        # a building with named rooms (IFC): tour them, the next goal in a room not yet
        # visited (each room equally likely, whatever its size); all seen: start again
        rooms = np.unique(graph.room[goals])
        rooms = rooms[rooms >= 0]
        fresh = np.array([r for r in rooms if r not in (visited or set())
                          and r != graph.room[current]], dtype=np.int64)
        if len(fresh) == 0 and visited is not None:
            visited.clear()
            fresh = rooms[rooms != graph.room[current]]
        if len(fresh):
            room = fresh[rng.integers(len(fresh))]
            cand = goals[graph.room[goals] == room]
            return int(cand[rng.integers(len(cand))])
    storeys = np.unique(graph.storey[goals])
    here = graph.storey[current]
    if len(storeys) > 1 and rng.random() < STOREY_CHANGE_PROB:
        cand = goals[graph.storey[goals] != here]
    else:
        cand = goals[graph.storey[goals] == here]
        far = np.linalg.norm(graph.points[cand, :2] - graph.points[current, :2], axis=1)
        if (far >= MIN_GOAL_DIST_M).any():
            cand = cand[far >= MIN_GOAL_DIST_M]
        else:
            cand = goals[goals != current]
    return int(cand[rng.integers(len(cand))])


def _direction(line: np.ndarray) -> np.ndarray:
    """Unit (x, y) direction from ``line[0]`` to the point HEADING_BASE_M along it."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(line[:, :2], axis=0), axis=1))]
    k = min(int(np.searchsorted(s, HEADING_BASE_M)), len(line) - 1)
    d = -(line[0, :2] - line[k, :2])
    n = np.linalg.norm(d)
    return d / n if n > 0 else np.array([1.0, 0.0])


def _turn_loop(leg: np.ndarray, heading_in: np.ndarray) -> np.ndarray:
    """Replace the start of ``leg`` by a circular turn of TURN_RADIUS_M from ``heading_in``
    to the leg's direction when it turns back sharply (the goal has GOAL_CLEARANCE_M of free
    floor, which holds the loop and the shortcut back onto the leg)."""
    out = _direction(leg)
    turn = np.arctan2(heading_in[0] * out[1] - heading_in[1] * out[0], heading_in @ out)
    if abs(np.degrees(turn)) <= TURN_LOOP_DEG:
        return leg
    side = 1.0 if turn >= 0 else -1.0
    normal = side * np.array([-heading_in[1], heading_in[0]])   # towards the loop's centre
    center = leg[0, :2] + TURN_RADIUS_M * normal
    n = max(2, int(np.ceil(abs(turn) * TURN_RADIUS_M / DENSE_STEP_M)))
    ang = np.linspace(0.0, turn, n)
    start = -normal
    c, s = np.cos(ang), np.sin(ang)
    arc_xy = center + TURN_RADIUS_M * np.column_stack(
        [c * start[0] - s * start[1], s * start[0] + c * start[1]])
    arc = np.column_stack([arc_xy, np.full(n, leg[0, 2])])
    # rejoin the leg HEADING_BASE_M from the goal
    dist = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(leg[:, :2], axis=0), axis=1))]
    k = min(int(np.searchsorted(dist, HEADING_BASE_M)), len(leg) - 1)
    return np.vstack([arc, leg[k:]])


def _dense_path(legs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate the legs and resample every DENSE_STEP_M of 3-D length; also the leg index
    of each sample."""
    pts = np.vstack([leg if i == 0 else leg[1:] for i, leg in enumerate(legs)])
    leg_id = np.concatenate([np.full(len(leg) - (i > 0), i) for i, leg in enumerate(legs)])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.r_[True, seg > 1e-9]
    pts, leg_id = pts[keep], leg_id[keep]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    q = np.arange(0.0, s[-1], DENSE_STEP_M)
    dense = np.column_stack([np.interp(q, s, pts[:, a]) for a in range(3)])
    idx = np.clip(np.searchsorted(s, q, side='right') - 1, 0, len(pts) - 1)
    return dense, leg_id[idx]


def _variable_smooth(path: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Gaussian smoothing with a per-sample std ``sigma (N,)`` in samples (0 = unchanged);
    ends are padded by repetition."""
    w_max = int(np.ceil(3 * sigma.max())) if len(sigma) else 0
    if w_max == 0:
        return path.copy()
    padded = np.pad(path, ((w_max, w_max), (0, 0)), mode='edge')
    s = np.maximum(sigma, 1e-6)[:, None]
    acc = np.zeros_like(path)
    norm = np.zeros((len(path), 1))
    n = len(path)
    for o in range(-w_max, w_max + 1):
        w = np.exp(-0.5 * (o / s) ** 2) * (abs(o) <= 3 * s + 1e-9)
        acc += w * padded[w_max + o:w_max + o + n]
        norm += w
    return acc / norm


def _smooth_safely(graph: NavGraph, raw: np.ndarray) -> np.ndarray:
    """Smooth ``raw (N, 3)``; where a smoothed segment hits the mesh or a sample leaves the
    walkable floor, halve the smoothing around it (SMOOTH_RETRIES times, then none)."""
    sigma = np.full(len(raw), SMOOTH_SIGMA_M / DENSE_STEP_M)
    window = int(np.ceil(3 * SMOOTH_SIGMA_M / DENSE_STEP_M))
    for attempt in range(SMOOTH_RETRIES + 1):
        path = _variable_smooth(raw, gaussian_filter1d(sigma, window / 3, mode='nearest'))
        bad = _conflicts(graph, path)
        if not bad.any():
            return path
        near = np.convolve(bad.astype(float), np.ones(2 * window + 1), mode='same') > 0
        sigma = np.where(near, 0.0 if attempt == SMOOTH_RETRIES - 1 else sigma / 2, sigma)
    log.debug('walk: %d samples kept unsmoothed', int(bad.sum()))
    return _variable_smooth(raw, np.where(bad, 0.0, sigma))


def _conflicts(graph: NavGraph, path: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: sample off the walkable floor or segment to the next one blocked."""
    bad = ~graph.on_floor(path)
    seg = segments_blocked(graph.mesh_map, path[:-1], path[1:])
    bad[:-1] |= seg
    bad[1:] |= seg
    return bad


def _timed_poses(path: np.ndarray, speed: np.ndarray, stamps: np.ndarray,
                 height_m: float) -> Trajectory:
    """Sample the floor path at ``stamps`` walking at ``speed (N,)`` m/s per sample."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    blend = max(1, int(round(SPEED_BLEND_M / DENSE_STEP_M)))
    v = np.convolve(np.pad(speed, blend, mode='edge'), np.ones(2 * blend + 1) / (2 * blend + 1),
                    mode='same')[blend:-blend]
    dt = np.diff(s) / (0.5 * (v[1:] + v[:-1]))
    t = np.r_[0.0, np.cumsum(dt)]
    if t[-1] < stamps[-1]:
        raise InputError(f'the planned walk lasts {t[-1]:.1f} s < {stamps[-1]:.1f} s requested')
    s_k = np.interp(stamps, t, s)
    pos = np.column_stack([np.interp(s_k, s, path[:, a]) for a in range(3)])
    d = np.gradient(path[:, :2], axis=0)
    yaw_path = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    yaw = np.interp(s_k, s, yaw_path)
    rate = 1.0 / np.median(np.diff(stamps)) if len(stamps) > 1 else 1.0
    yaw = gaussian_filter1d(yaw, YAW_SMOOTH_S * rate, mode='nearest')
    pos[:, 2] += height_m
    return Trajectory(stamps, make_pose(pos, quat_from_yaw(yaw)))


# ---------------------------------------------------------------------- odometry
def odometry_with_drift(traj: Trajectory, rng: np.random.Generator,
                        trans_drift: float = TRANS_DRIFT,
                        yaw_drift: float = YAW_DRIFT) -> Trajectory:
    """The trajectory as an odometry source would report it (see the module docstring).

    Args:
        traj: true poses (map frame).
        rng: random generator of the drift.
        trans_drift: translation noise per axis of each increment, m / sqrt(m travelled).
        yaw_drift: yaw noise of each increment, rad / sqrt(m travelled).

    Returns:
        :class:`Trajectory` with the same stamps; poses in the odom frame, the first one the
        identity. With zero drift, pose k equals ``geometry.relative(traj.poses[0],
        traj.poses[k])``.
    """
    if trans_drift < 0 or yaw_drift < 0:
        raise InputError('odometry drift parameters must be >= 0')
    rot = Rotation.from_quat(traj.poses[:, 3:7])
    r_mat = rot.as_matrix()
    p = traj.positions
    # body-frame increments k-1 -> k
    d_r = np.einsum('kji,kjl->kil', r_mat[:-1], r_mat[1:])
    d_p = np.einsum('kji,kj->ki', r_mat[:-1], p[1:] - p[:-1])
    dist = np.linalg.norm(d_p, axis=1)
    root = np.sqrt(dist)[:, None]
    d_p = d_p + rng.normal(size=d_p.shape) * trans_drift * root
    yaw_err = rng.normal(size=len(dist)) * yaw_drift * root[:, 0]
    d_r = np.einsum('kij,kjl->kil', d_r, Rotation.from_euler('z', yaw_err[:, None]).as_matrix())
    out_r = np.empty_like(r_mat)
    out_p = np.empty_like(p)
    out_r[0], out_p[0] = np.eye(3), 0.0
    for k in range(1, len(p)):
        out_p[k] = out_p[k - 1] + out_r[k - 1] @ d_p[k - 1]
        out_r[k] = out_r[k - 1] @ d_r[k - 1]
    return Trajectory(traj.stamps.copy(), make_pose(out_p, Rotation.from_matrix(out_r).as_quat()))


# ---------------------------------------------------------------------- TUM files
def write_tum(path: str | Path, traj: Trajectory) -> None:
    """Write ``t x y z qx qy qz qw`` lines (TUM RGB-D format), every float in its shortest
    exact representation, so :func:`read_tum` returns identical arrays."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = np.column_stack([traj.stamps, traj.poses])
    with path.open('w') as f:
        f.write('# timestamp tx ty tz qx qy qz qw\n')
        for row in rows:
            f.write(' '.join(repr(float(v)) for v in row) + '\n')


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory (``#`` comments and blank lines skipped).

    Raises:
        InputError: missing file or a line without exactly 8 numbers.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f'trajectory file {path} does not exist')
    rows = []
    with path.open() as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line or line.startswith('#'):
                continue
            fields = line.replace(',', ' ').split()
            try:
                values = [float(v) for v in fields]
            except ValueError:
                values = []
            if len(values) != 8:
                raise InputError(f'{path}:{n}: expected 8 numbers "t x y z qx qy qz qw", '
                                 f'got "{line[:80]}"')
            rows.append(values)
    if not rows:
        raise InputError(f'{path} holds no poses')
    data = np.array(rows, dtype=np.float64)
    return Trajectory(data[:, 0], data[:, 1:])
