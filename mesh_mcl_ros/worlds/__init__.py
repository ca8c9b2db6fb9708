"""Procedural benchmark buildings modelled on the paper's four datasets, and as-built variants.

``build_world(name, seed)`` returns a triangle mesh made of real geometry (slabs, walls with
door openings, stairs with steps and landings, an elevator shaft) that is a pure function of
``(name, seed)``: the same arguments give byte-identical vertices and faces.
``as_built(mesh, level, seed)`` returns the building the robot meets on site (clutter, changed
partitions, doors open or closed); ``load_building_mesh(spec)`` accepts a world name or a file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh

from mesh_mcl_ros.config import MeshConfig
from mesh_mcl_ros.mesh import load_mesh
from mesh_mcl_ros.worlds.asbuilt import as_built, LEVELS
from mesh_mcl_ros.worlds.layouts import build_apartment, build_hall, build_site, build_stairwell
from mesh_mcl_ros.worlds.primitives import LAYOUT_KEY, PARTS_KEY, WorldError


@dataclass(frozen=True)
class WorldSpec:
    """One benchmark building.

    Attributes:
        name: the world's name (``mesh-mcl world build NAME``).
        dataset: the paper dataset it stands in for.
        storeys: number of floors.
        target_volume_m3: the dataset's navigable volume in the paper (Sec. IV).
        description: one line for ``mesh-mcl world list``.
        builder: ``rng -> trimesh.Trimesh``.
    """

    name: str
    dataset: str
    storeys: int
    target_volume_m3: float
    description: str
    builder: Callable[[np.random.Generator], trimesh.Trimesh]


WORLDS: dict[str, WorldSpec] = {
    'hall': WorldSpec('hall', 'Hilti 2022 exp06', 1, 1193.0,
                      'one storey, large open area with pillars and few partitions', build_hall),
    'apartment': WorldSpec('apartment', 'GrandTour CON-3', 2, 1184.0,
                           'two storeys of small rooms joined by a staircase', build_apartment),
    'stairwell': WorldSpec('stairwell', 'Stairwell', 3, 2470.0,
                           'three bare, self-similar storeys around an elevator shaft',
                           build_stairwell),
    'site': WorldSpec('site', 'Aesch', 3, 9719.0,
                      'three storeys, two with near-identical room layouts', build_site),
}


def build_world(name: str, seed: int = 0) -> trimesh.Trimesh:
    """Build benchmark world ``name`` (a key of :data:`WORLDS`).

    Args:
        name: ``hall``, ``apartment``, ``stairwell`` or ``site``.
        seed: moves doors, pillars and niches by a few decimetres; same seed, same bytes.

    Returns:
        ``trimesh.Trimesh`` in metres, z up, the ground floor top at z = 0; its ``metadata``
        holds the part face ranges and the layout (doors, stairs) used by :func:`as_built`.

    Raises:
        WorldError: for an unknown name.
    """
    if name not in WORLDS:
        raise WorldError(f'unknown world "{name}"; choose one of {", ".join(WORLDS)} '
                         '(or give a mesh file path)')
    mesh = WORLDS[name].builder(np.random.default_rng(seed))
    mesh.metadata[LAYOUT_KEY]['seed'] = int(seed)
    return mesh


def load_building_mesh(spec: str, cfg: MeshConfig | None = None) -> trimesh.Trimesh:
    """A world name -> :func:`build_world` (seed 0); anything else is a mesh / IFC file path
    read with :func:`mesh_mcl_ros.mesh.load_mesh` (``cfg``: its IFC options).

    Raises:
        MeshLoadError: when ``spec`` is neither a world name nor a readable mesh file.
    """
    if spec in WORLDS:
        return build_world(spec)
    return load_mesh(Path(spec), cfg)


__all__ = ['LAYOUT_KEY', 'LEVELS', 'PARTS_KEY', 'WORLDS', 'WorldError', 'WorldSpec',
           'as_built', 'build_world', 'load_building_mesh']
