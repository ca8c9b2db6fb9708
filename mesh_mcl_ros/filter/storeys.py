"""The model's storey, hedged (beyond the paper; ``filter.map_inject_storeys``, map mode).

Construction sites repeat their floors: the same grid, the same cores, the same stair. A
scan on storey 2 then looks like one at the same x, y on storey 3, and the learned model,
which has to pick one, is right about the storey hardly more often than chance (the
stairwell's confidence decoder: 45 % of its place-recognition estimates on the right one of
three storeys, while 94 % lie within 4 m). Its x, y and heading are much better than its
storey. In map mode the filter therefore hedges the storey:

* injection (:meth:`StoreyHedge.move`, ``filter.map_inject_storeys``, on by default): next
  to the ``filter.map_inject_k`` poses around the model's means it injects that share as
  many more on other storeys (the model's own proposals are not thinned: moving half of
  them instead measured worse on the apartment, where the model knows its storey);
* weighting (:meth:`StoreyHedge.widen`, ``filter.map_storey_weight``, off by default): that
  share of every MoG component's weight goes to copies of it on the other storeys of its
  vertical line. With the injection alone a model that is sure of the wrong storey keeps
  the filter there (the MoG term, a few decimetres wide in z, outweighs what the map says
  for another storey; ``test/test_filter_storeys.py``), but the trained models are rarely
  that sure, and the widening also discounts a model that knows its storey: on evaluation
  seed 2 it cost the apartment's Reinit Recall@1 m 0.83 -> 0.65 (``FilterConfig``).

"Another storey" is a standable floor (``mesh.floors``' rules: 2-10 m free above it, facing
up, not inside a solid) on the vertical line through the point, at least
``floors.min_clearance_m`` from the point's own floor (the highest one below it), at the
same height above it; a pose takes one of them at random. The beam likelihood in the mesh
then weighs the storeys against each other at every step: where the building differs
between them (doors, openings, the stair's turn) the right storey gains a little per scan,
and over a walk the cloud settles on it (stairwell, light as-built: at the true x, y and
heading the true storey beats the other two in 83 % of the scans with 64 beams).

Points whose line has no other floor (single-storey buildings, atria) are left as they are.
"""

from __future__ import annotations

import numpy as np

from mesh_mcl_ros.config import Config, FilterConfig, FloorConfig
from mesh_mcl_ros.model.mog import MoG


class StoreyHedge:
    """Other-storey copies of poses and of MoG components (module docstring).

    Args:
        mesh_map: a ``mesh.MeshMap`` of the map.
        floors: the ``floors`` section (what counts as a standable floor).
        height_m: sensor height above its floor assumed for a point that has no floor below
            it on its line (``poses.height_mean_m``).
    """

    def __init__(self, mesh_map, floors: FloorConfig, height_m: float) -> None:
        self.mesh_map = mesh_map
        self.floors = floors
        self.height_m = float(height_m)

    def levels(self, positions: np.ndarray) -> list[tuple[float, np.ndarray]]:
        """For every position ``(M, 3)``: ``(own, others)``, the height (m) of its own floor
        (the highest floor below it on its vertical line; without one, ``height_m`` below
        it) and the heights ``(S_i,)`` of the other storeys' floors on that line (empty:
        none; a position whose line has no floor at all: ``(nan, empty)``)."""
        from mesh_mcl_ros.mesh.floors import floors_on_lines

        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        out = [(float('nan'), np.empty(0)) for _ in range(len(pos))]
        if len(pos) == 0:
            return out
        line, z = floors_on_lines(self.mesh_map, pos[:, :2], self.floors)
        for i in np.unique(line):
            zs = np.asarray(z[line == i], dtype=np.float64)
            below = zs[zs <= pos[i, 2]]
            own = float(below[-1]) if len(below) else float(pos[i, 2] - self.height_m)
            out[i] = (own, zs[np.abs(zs - own) >= self.floors.min_clearance_m])
        return out

    def shifts(self, positions: np.ndarray) -> list[np.ndarray]:
        """For every position ``(M, 3)``: the z shifts ``(S_i,)`` that put it at the same
        height above each other storey's floor on its vertical line (empty: none)."""
        return [others - own for own, others in self.levels(positions)]

    def move(self, poses: np.ndarray, rng: np.random.Generator
             ) -> tuple[np.ndarray, np.ndarray]:
        """``(moved poses (K, 7), moved (K,) bool)``: each pose at the same height above a
        floor of another storey on its vertical line, drawn uniformly among them (unchanged
        where there is none); heading and tilt kept."""
        out = np.array(poses, dtype=np.float64).reshape(-1, 7)
        moved = np.zeros(len(out), bool)
        for i, dz in enumerate(self.shifts(out[:, :3])):
            if len(dz):
                out[i, 2] += dz[rng.integers(len(dz))]
                moved[i] = True
        return out, moved

    def widen(self, mog: MoG, share: float) -> MoG:
        """``mog`` with ``share`` of every component's weight spread evenly over copies of it
        on the other storeys of its line (components with none keep their weight): the
        filter's weights then hold the model to its x, y and heading but only in part to its
        storey. ``share`` 0 returns ``mog``."""
        if share <= 0:
            return mog
        idx, dz, w = [], [], []
        for k, shifts in enumerate(self.shifts(mog.means)):
            keep = 1.0 - share if len(shifts) else 1.0
            idx += [k] + [k] * len(shifts)
            dz += [0.0] + list(shifts)
            w += [mog.weights[k] * keep] + [mog.weights[k] * share / max(len(shifts), 1)] \
                * len(shifts)
        if len(idx) == len(mog.means):
            return mog
        idx = np.asarray(idx)
        means = mog.means[idx] + np.outer(dz, [0.0, 0.0, 1.0])
        return MoG(means, mog.sigmas[idx], np.asarray(w), mog.beta,
                   yaws=None if mog.yaws is None else mog.yaws[idx], yaw_sigma=mog.yaw_sigma,
                   groups=None if mog.groups is None else mog.groups[idx])


def storey_hedge(mesh_map, cfg: Config, fc: FilterConfig | None = None) -> StoreyHedge | None:
    """The map-mode hedge of ``cfg`` (``fc``: its filter section as edited by the caller);
    None when ``filter.map_inject_storeys``, ``filter.map_storey_weight`` and
    ``filter.map_storey_test_beams`` are all 0 (the storey test needs the hedge's floors; a
    hedge with the first two at 0 leaves injection and weights as without it)."""
    fc = cfg.filter if fc is None else fc
    if fc.map_inject_storeys <= 0 and fc.map_storey_weight <= 0 \
            and fc.map_storey_test_beams == 0:
        return None
    return StoreyHedge(mesh_map, cfg.floors, cfg.poses.height_mean_m)
