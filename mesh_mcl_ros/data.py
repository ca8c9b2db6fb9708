"""Training data: LiDAR scans simulated in the building mesh (paper Sec. III-A), on the fly.

A :class:`SceneSource` is a small picklable recipe that builds the heavy objects (the
ray-casting map, floors, pose sampler, simulator) once per process -- in each DataLoader
worker, which are started with ``spawn`` so that no Open3D / TBB state crosses a fork.
:class:`SimulatedScans` is an infinite ``IterableDataset`` of whole batches: sampled poses,
preprocessed scans, the PointNet++ grouping indices (computed here, in the worker, so the
training process only runs the network) and the ground-truth sensor positions.

Seeding: batch ``j`` of epoch ``e`` on DDP rank ``r`` is drawn from
``numpy.random.SeedSequence([train.seed, r, e, j])`` -- finer than a per-worker stream, so the
data are the same whatever ``train.num_workers`` is, and a run resumed at epoch ``e`` sees
exactly the batches the uninterrupted run saw. Workers interleave round-robin (batch ``g`` of
the stream comes from worker ``g % num_workers``), which is how the DataLoader collects them.

The points of every scan are put in random order (the FPS start, index 0, is then a random
point, as in PointNet++ training).
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
from typing import Callable, Iterator, Protocol

import numpy as np
import torch
from torch.utils.data import get_worker_info, IterableDataset
import trimesh

from mesh_mcl_ros.config import Config, ModelConfig
from mesh_mcl_ros.errors import InputError, MeshMclError
from mesh_mcl_ros.model.grouping import group_batch

log = logging.getLogger(__name__)

#: Tag mixed into the seed of the fixed validation set (distinct from every rank / epoch).
VALIDATION_SEED_TAG = 2 ** 31 - 1
#: Fresh pose draws tried when a sampled pose sees nothing within the range limits.
MAX_POSE_RETRIES = 10


@dataclass
class Scene:
    """What the data pipeline needs of one building.

    Attributes:
        sample_poses: ``(n, rng) -> (n, 7)`` sensor poses, map frame.
        simulate: ``(poses (B, 7), rng) -> (B, N, 3)`` float32 preprocessed scans, sensor
            frame; raises :class:`InputError` when a pose sees nothing.
        fingerprint: mesh fingerprint (``MeshMap.fingerprint``).
        volume_m3: navigable volume V, m^3.
        bounds: ``(2, 3)`` ``[min, max]`` corner of the mesh, metres.
    """

    sample_poses: Callable[[int, np.random.Generator], np.ndarray]
    simulate: Callable[[np.ndarray, np.random.Generator], np.ndarray]
    fingerprint: str
    volume_m3: float
    bounds: np.ndarray
    #: ``(n, rng, noise_scale, dropout, variant) -> (poses (n, 7), scans)``: poses sampled
    #: and simulated with the noise sigmas scaled, another dropout probability and, for
    #: ``variant >= 0``, in the cluttered variant ``variant`` of the map (its own floors, so
    #: that no pose is inside an item) -- the domain randomisation of the cached data; None:
    #: not supported (``sample_poses`` + ``simulate`` are used).
    simulate_noisy: Callable[..., tuple[np.ndarray, np.ndarray]] | None = None
    #: Number of cluttered variants ``simulate_noisy`` knows (``train.clutter_variants``).
    num_variants: int = 0
    #: The map's wall-direction histogram (``walls``), for the heading search.
    wall_histogram: np.ndarray | None = None
    #: ``MeshMap.legacy_fingerprint``: checkpoints written before the order-independent
    #: fingerprint carry it (``--resume`` accepts both).
    legacy_fingerprint: str = ''


class SceneSource(Protocol):
    """A picklable recipe for a :class:`Scene` (built once per process)."""

    def build(self) -> Scene: ...


class BuildingSource:
    """The real source: a building mesh + config -> ``Building`` + ``LidarSimulator``.

    Args:
        mesh: the building mesh (metres, z up).
        cfg: the resolved config (``sensor``, ``noise``, ``preprocess``, ``floors``, ``volume``,
            ``poses`` sections are used).
    """

    def __init__(self, mesh: trimesh.Trimesh, cfg: Config) -> None:
        self.mesh = mesh
        self.cfg = cfg

    def build(self) -> Scene:
        from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
        from mesh_mcl_ros.mesh import Building

        import dataclasses

        from mesh_mcl_ros.walls import mesh_wall_histogram

        building = Building.from_mesh(self.mesh, self.cfg)
        pattern = get_pattern(self.cfg.sensor)
        noise = self.cfg.noise
        sim = LidarSimulator(building.mesh_map, pattern, noise)
        pre = self.cfg.preprocess

        variants = clutter_variants(self.mesh, self.cfg, self.cfg.train.clutter_variants)

        def simulate_noisy(n: int, rng: np.random.Generator, scale: float, dropout: float,
                           variant: int = -1) -> tuple[np.ndarray, np.ndarray]:
            varied = dataclasses.replace(
                noise, direction_sigma_deg=noise.direction_sigma_deg * scale,
                range_sigma_m=noise.range_sigma_m * scale, dropout_prob=dropout)
            where = building if variant < 0 else variants[variant]
            poses = where.sampler.sample(n, rng)
            sim_v = LidarSimulator(where.mesh_map, pattern, varied)
            return poses, sim_v.scan_batch(poses, rng, pre)

        return Scene(
            sample_poses=building.sampler.sample,
            simulate=lambda poses, rng: sim.scan_batch(poses, rng, pre),
            fingerprint=building.mesh_map.fingerprint,
            legacy_fingerprint=building.mesh_map.legacy_fingerprint,
            volume_m3=float(building.volume_m3),
            bounds=np.asarray(building.mesh_map.bounds, dtype=np.float64),
            simulate_noisy=simulate_noisy,
            num_variants=len(variants),
            wall_histogram=mesh_wall_histogram(building.mesh_map.vertices,
                                               building.mesh_map.faces))


#: Seeds of the cluttered training variants start here (the evaluation's as-built variants
#: use ``eval.seed``, 1 by default: never one of these).
CLUTTER_SEED_BASE = 10_000


def clutter_variants(mesh: trimesh.Trimesh, cfg: Config, n: int) -> list:
    """``n`` cluttered variants of the map (``mesh.Building`` each) for training: generic clutter
    and added partition panels (``worlds.as_built``; with ``train.layout_edits`` and a mesh
    that carries a layout also removed partitions and closed doors, and an IFC model's door
    leaves closed: each door is drawn open or closed per copy), alternately at the
    ``light`` and ``heavy`` density, seeds ``CLUTTER_SEED_BASE + k``. The map itself is never
    changed."""
    if n <= 0:
        return []
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.mesh.ifc import DOOR_LEAVES_KEY
    from mesh_mcl_ros.worlds.asbuilt import as_built
    from mesh_mcl_ros.worlds.primitives import LAYOUT_KEY, PARTS_KEY

    base = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=False)
    if cfg.train.layout_edits:   # the layout (parts, doors) lets as_built edit partitions/doors
        base.metadata.update({k: v for k, v in mesh.metadata.items()
                              if k in (PARTS_KEY, LAYOUT_KEY, DOOR_LEAVES_KEY)})
    try:
        return [Building.from_mesh(as_built(base, ('light', 'heavy')[k % 2],
                                            CLUTTER_SEED_BASE + k, cfg.floors), cfg)
                for k in range(n)]
    except MeshMclError as exc:   # e.g. the clutter placement finds no floor in this mesh
        log.warning('no cluttered training variants for this mesh (%s); training on the '
                    'bare map only (train.clutter_variants=0 silences this)', exc)
        return []


def batch_rng(seed: int, rank: int, epoch: int, step: int) -> np.random.Generator:
    """The generator of one training batch (module docstring)."""
    return np.random.default_rng(np.random.SeedSequence([seed, rank, epoch, step]))


def make_batch(scene: Scene, model_cfg: ModelConfig, batch_size: int,
               rng: np.random.Generator) -> dict:
    """Simulate one batch.

    Returns:
        ``{'points': (B, N, 3) float32 tensor (sensor frame, m), 'fps': [(B, S_l) int64],
        'ball': [(B, S_l, k_l) int64], 'gt': (B, 3) float32 (sensor position, map frame, m),
        'poses': (B, 7) float64 tensor}``.
    """
    poses = scene.sample_poses(batch_size, rng)
    for attempt in range(MAX_POSE_RETRIES + 1):
        try:
            points = scene.simulate(poses, rng)
            break
        except InputError:
            if attempt == MAX_POSE_RETRIES:
                raise
            poses = scene.sample_poses(batch_size, rng)
    points = np.asarray(points, dtype=np.float32)
    order = np.argsort(rng.random(points.shape[:2]), axis=1)
    points = np.take_along_axis(points, order[..., None], axis=1)
    fps, ball = group_batch(points, model_cfg.sa_npoints, model_cfg.sa_radii,
                            model_cfg.sa_nsamples)
    return {
        'points': torch.from_numpy(np.ascontiguousarray(points)),
        'fps': [torch.from_numpy(f) for f in fps],
        'ball': [torch.from_numpy(b) for b in ball],
        'gt': torch.from_numpy(poses[:, :3].astype(np.float32)),
        'poses': torch.from_numpy(np.asarray(poses, dtype=np.float64)),
    }


class SimulatedScans(IterableDataset):
    """Infinite stream of simulated training batches (module docstring).

    Args:
        source: builds the scene in each process.
        cfg: resolved config (``model`` grouping, ``train.seed`` / ``batch_size`` /
            ``steps_per_epoch``).
        start_epoch: epoch of the first batch (resume).
        rank: DDP rank (0 without DDP).

    Every item is a :func:`make_batch` dict plus ``'epoch'`` and ``'step'`` ints.
    """

    def __init__(self, source: SceneSource, cfg: Config, start_epoch: int = 0,
                 rank: int = 0) -> None:
        super().__init__()
        self.source = source
        self.cfg = cfg
        self.start_epoch = int(start_epoch)
        self.rank = int(rank)
        self._scene: Scene | None = None

    def scene(self) -> Scene:
        """The scene, built on first use in this process."""
        if self._scene is None:
            self._scene = self.source.build()
        return self._scene

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state['_scene'] = None  # rebuilt in each worker
        return state

    def __iter__(self) -> Iterator[dict]:
        info = get_worker_info()
        worker, num_workers = (info.id, info.num_workers) if info is not None else (0, 1)
        scene = self.scene()
        tc = self.cfg.train
        g = worker
        while True:
            epoch = self.start_epoch + g // tc.steps_per_epoch
            step = g % tc.steps_per_epoch
            batch = make_batch(scene, self.cfg.model, tc.batch_size,
                               batch_rng(tc.seed, self.rank, epoch, step))
            batch['epoch'] = epoch
            batch['step'] = step
            yield batch
            g += num_workers


def validation_batches(scene: Scene, cfg: Config) -> list[dict]:
    """The fixed, seeded validation set (``train.val_size`` scans) in batches of
    ``train.batch_size`` (:func:`make_batch` dicts)."""
    rng = np.random.default_rng(np.random.SeedSequence([cfg.train.seed, VALIDATION_SEED_TAG]))
    out = []
    left = cfg.train.val_size
    while left > 0:
        n = min(left, cfg.train.batch_size)
        out.append(make_batch(scene, cfg.model, n, rng))
        left -= n
    return out
