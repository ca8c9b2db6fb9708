"""``mesh-mcl demo``: global localization of a simulated walk through the real ROS node.

The ROS-free half of the demo (the node + replay half is :mod:`mesh_mcl_ros.ros.demo_run`,
which imports nothing from here: this module calls it, never the other way).
:func:`run_demo` runs the stages and prints the wall time of each to stderr:

1. **world**: the map (a benchmark world, by default ``apartment`` built with
   :data:`WORLD_SEED`, or the user's mesh) as a :class:`~mesh_mcl_ros.mesh.Building`, and its
   as-built variant (``worlds.as_built``: clutter, closed doors, added partitions), in which
   the scans are simulated, so the map and the world differ as on a real site;
2. **model**: the exported observation model, checked against the map's fingerprint and
   warmed up (TorchScript's first calls are slow) before any cloud arrives;
3. **bag**: a walk planned in the as-built world (``trajectories.generate_walk``: round its
   clutter and closed doors, as the evaluation's walks), recorded as an mcap
   bag with ``simulate-bag``'s message layout (:func:`simulate_walk_bag`: full XT32 clouds at
   :data:`CLOUD_RATE_HZ`, drifting odometry and ground truth at :data:`ODOM_RATE_HZ`);
4. **localize**: the bag replayed in real time into a ``LocalizerNode`` started from a global
   (uniform) initialisation, in one process on a private DDS domain; a listener collects
   ``pose``, ``particle_cloud``, ``hypotheses`` and ``/diagnostics`` as a user would see them,
   and one line per filter update goes to stdout;
5. **summary**: errors against the bag's ``/ground_truth`` (interpolated at the update
   stamps), time to first fix within :data:`FIX_RADIUS_M`, Recall@1 m / 0.5 m after the first
   fix and overall, mean error (``summary.json``, ``updates.csv``, ``config.yaml``);
6. **pictures**: the particles converging over each storey's floor plan (an animated GIF and
   a PNG strip of key frames), estimated vs true trajectory per storey, error and beta over
   time (:mod:`mesh_mcl_ros.plots.demo_plots`).

Choices the paper leaves open: clouds at 2 Hz rather than the XT32's 10 Hz (the filter
updates at <= 1 Hz, ``node.max_update_rate_hz``, so 10 Hz would only make the bag five times
larger: ~3 MB per cloud); a first fix is the first update within 1 m (3-D) of the truth.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
from dataclasses import dataclass, field
import json
import logging
import os
from pathlib import Path
import shutil
import sys
import time
from typing import Any, Callable, Iterator, Optional, TYPE_CHECKING

import numpy as np

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import ASSETS_DIR, Config
from mesh_mcl_ros.errors import InputError, ModelFileError
from mesh_mcl_ros.metrics import yaw_errors_deg
from mesh_mcl_ros.model.mog import MoG


if TYPE_CHECKING:   # the node half produces them; data flows demo -> ros.demo_run only
    from mesh_mcl_ros.ros.demo_run import NodeUpdate

log = logging.getLogger(__name__)

#: The demo world and the seed of its map (the shipped model is trained on exactly this mesh;
#: ``--seed`` varies the walk, the noise and the as-built variant, never the map).
DEFAULT_WORLD = 'apartment'
WORLD_SEED = 0
#: Walk length, seconds: the full demo and ``--quick`` (the test).
DURATION_S = 60.0
QUICK_DURATION_S = 25.0
#: PointCloud2 rate of the bag (see the module docstring) and odometry / ground-truth rate, Hz.
CLOUD_RATE_HZ = 2.0
ODOM_RATE_HZ = 50.0
#: A fix: an update within this 3-D distance of the truth, metres; the tighter radius of the
#: summary's second recall.
FIX_RADIUS_M = 1.0
TIGHT_RADIUS_M = 0.5
#: Recall radii of the registration's scale, after the first fix (issue 11).
REFINE_RADII_M = (0.25, 0.1)
#: Output names inside ``--out``.
BAG_NAME = 'walk_bag'
#: Animation frames at most (updates are subsampled evenly): full demo and ``--quick``.
GIF_FRAMES = 90
QUICK_GIF_FRAMES = 8
#: Key frames of the PNG strip.
STRIP_FRAMES = 6
#: Model calls before the replay starts (TorchScript profiles and optimises the first two).
WARMUP_CALLS = 2
#: Private DDS domain: ``DOMAIN_BASE + pid % DOMAIN_SPAN`` unless ``--domain-id`` is given
#: (ids 0-101 are safe on Linux; 0 is left to the user's robots).
DOMAIN_BASE = 1
DOMAIN_SPAN = 100
#: Ground-truth oracle (``--oracle``, the test's plumbing check): the true component's weight
#: and sigma, the beta it reports, and the number of decoy components at random floor points.
ORACLE_WEIGHT = 0.6
ORACLE_SIGMA_M = 0.3
ORACLE_BETA = 0.9
ORACLE_DECOYS = 2


#: ``summary.json``'s ``source`` of ``--no-model``.
NO_MODEL_SOURCE = 'no model: single-scan search of the mesh (locate) + map likelihood'


# ---------------------------------------------------------------------------------- options
@dataclass
class DemoOptions:
    """What ``mesh-mcl demo`` runs (the command-line flags)."""

    world: Optional[str] = None        #: benchmark world name (default :data:`DEFAULT_WORLD`)
    mesh: Optional[str] = None         #: or a mesh / IFC file as the map
    model: Optional[str] = None        #: exported model (default ``assets/<world>.pt``)
    out: Path = Path('results/demo')
    duration_s: Optional[float] = None  #: default :data:`DURATION_S` / :data:`QUICK_DURATION_S`
    as_built: str = 'light'
    seed: int = 0
    quick: bool = False
    cloud_rate_hz: float = CLOUD_RATE_HZ
    odom_rate_hz: float = ODOM_RATE_HZ
    replay_rate: float = 1.0           #: bag playback speed factor (1: real time)
    domain_id: Optional[int] = None
    oracle: bool = False               #: ground-truth oracle instead of the model
    #: no model: the first scan located in the mesh (``locate.seed_filter``), the map
    #: likelihood alone weighs the particles
    no_model: bool = False

    @property
    def walk_s(self) -> float:
        if self.duration_s is not None:
            return float(self.duration_s)
        return QUICK_DURATION_S if self.quick else DURATION_S

    @property
    def map_name(self) -> str:
        return Path(self.mesh).stem if self.mesh else (self.world or DEFAULT_WORLD)

    def validate(self) -> None:
        """Raises InputError for values the demo cannot run with."""
        if self.world and self.mesh:
            raise InputError('give either --world or --mesh, not both')
        if self.no_model and (self.model or self.oracle):
            raise InputError('--no-model excludes --model and --oracle')
        if self.walk_s <= 0 or self.cloud_rate_hz <= 0 or self.replay_rate <= 0:
            raise InputError('--duration, --cloud-rate and --rate must be > 0')
        if self.odom_rate_hz < self.cloud_rate_hz:
            raise InputError('the odometry rate must be >= the cloud rate')
        if self.domain_id is not None and not 0 <= self.domain_id <= 232:
            raise InputError(f'--domain-id {self.domain_id} must lie in 0..232 (ROS 2)')


def default_domain_id() -> int:
    """A DDS domain id private to this process (:data:`DOMAIN_BASE`, :data:`DOMAIN_SPAN`)."""
    return DOMAIN_BASE + os.getpid() % DOMAIN_SPAN


def training_hint(opts: DemoOptions) -> str:
    """The commands that make a model for the demo's map."""
    spec = opts.mesh or opts.world or DEFAULT_WORLD
    run = f'runs/{opts.map_name}'
    return (f'train one with "mesh-mcl train --mesh {spec} --out {run}" (it writes '
            f'{run}/model.pt) and pass "--model {run}/model.pt"')


def resolve_model(opts: DemoOptions) -> Path:
    """The model file of the demo: ``--model``, else the shipped ``assets/<world>.pt``.

    Raises:
        ModelFileError: the file does not exist (the message names the training command).
    """
    if opts.model:
        path = Path(opts.model)
        if not path.is_file():
            raise ModelFileError(f'model file {path} does not exist; {training_hint(opts)}')
        return path
    if opts.mesh:
        raise ModelFileError(f'--mesh needs --model (the shipped model knows only the '
                             f'{DEFAULT_WORLD} world) or --no-model; {training_hint(opts)}')
    path = ASSETS_DIR / f'{opts.world or DEFAULT_WORLD}.pt'
    if not path.is_file():
        raise ModelFileError(f'no shipped model {path}; {training_hint(opts)}, or run '
                             '"mesh-mcl demo --oracle" to check the ROS plumbing without one')
    return path


# ---------------------------------------------------------------------------------- stages
@contextlib.contextmanager
def stage(name: str, timings: dict[str, float]) -> Iterator[None]:
    """Time one demo stage; ``timings[name]`` gets its wall time (s), stderr a line."""
    print(f'[demo] {name} ...', file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[name] = time.perf_counter() - t0
        print(f'[demo] {name}: {timings[name]:.1f} s', file=sys.stderr, flush=True)


@dataclass
class DemoScene:
    """The map and the world the robot walks through.

    Attributes:
        name: the map's name (world name or mesh file stem).
        map_mesh: the map (``trimesh.Trimesh``), what the localizer knows.
        building: its :class:`~mesh_mcl_ros.mesh.Building` (floors, V, pose sampler).
        world_map: the as-built variant's ray-casting map, where scans are simulated.
        floor_heights: ``(S,)`` storey heights of the map, metres.
        walk_building: the as-built variant's Building, where the walk is planned (round its
            clutter and closed doors, as the evaluation's walks); the map's for ``none``.
    """

    name: str
    map_mesh: Any
    building: Any
    world_map: Any
    floor_heights: np.ndarray
    walk_building: Any = None


def build_scene(opts: DemoOptions, cfg: Config) -> DemoScene:
    """Stage 1: the map as a Building and its as-built variant (seeded by ``opts.seed``)."""
    from mesh_mcl_ros.mesh import Building, load_mesh
    from mesh_mcl_ros.worlds import as_built, build_world

    map_mesh = load_mesh(Path(opts.mesh), cfg.mesh) if opts.mesh else \
        build_world(opts.world or DEFAULT_WORLD, WORLD_SEED)
    building = Building.from_mesh(map_mesh, cfg)
    walk_building = building if opts.as_built == 'none' else \
        Building.from_mesh(as_built(map_mesh, opts.as_built, opts.seed, cfg.floors), cfg)
    heights = np.asarray(building.floor_heights(), dtype=np.float64)
    if len(heights) == 0:
        heights = np.array([float(np.min(building.floor_points[:, 2]))])
    return DemoScene(opts.map_name, map_mesh, building, walk_building.mesh_map, heights,
                     walk_building)


@dataclass
class WalkBag:
    """The simulated bag and what was simulated into it.

    Attributes:
        path: the mcap bag directory.
        walk: the LiDAR poses of the walk in the map (``trajectories.Trajectory``, stamps
            from 0 s).
        start_ns: bag time of the walk's first stamp, ns.
        n_clouds: PointCloud2 messages written.
        size_bytes: the bag's size on disk.
    """

    path: Path
    walk: Any
    start_ns: int
    n_clouds: int
    size_bytes: int

    def stamps_s(self) -> np.ndarray:
        """``(T,)`` bag-time seconds of the walk's poses (the message header stamps)."""
        return self.start_ns / 1e9 + (self.walk.stamps - self.walk.stamps[0])


def simulate_walk_bag(scene: DemoScene, cfg: Config, path: Path, duration_s: float,
                      cloud_rate_hz: float, odom_rate_hz: float,
                      rng: np.random.Generator) -> WalkBag:
    """Stage 3: a walk planned and ray-cast in the as-built world, as an mcap bag.

    The same topics, frames and message layout as ``mesh-mcl simulate-bag`` (whose helpers
    :func:`~mesh_mcl_ros.ros.sim_clouds.xt32_cloud` and ``body_twist`` do the work):
    ``/points`` (full XT32 pattern, ``cloud_rate_hz``), ``/odom`` (drifting, from the
    identity) and ``/ground_truth`` (base in map) at ``odom_rate_hz``. ``path`` is replaced.
    """
    from mesh_mcl_ros.commands.simulate_bag import write_walk
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
    from mesh_mcl_ros.ros.bag_io import BagWriter
    from mesh_mcl_ros.trajectories import generate_walk, odometry_with_drift

    sim = LidarSimulator(scene.world_map, get_pattern(cfg.sensor, full=True), cfg.noise)
    walk = generate_walk(scene.walk_building or scene.building, duration_s, odom_rate_hz, rng)
    drifted = odometry_with_drift(walk, rng)
    extrinsic = np.asarray(cfg.node.lidar_extrinsic, float)
    step = max(1, int(round(odom_rate_hz / cloud_rate_hz)))
    if path.exists():
        shutil.rmtree(path)
    with BagWriter(path, 'mcap') as bag:
        n_clouds, start_ns = write_walk(bag, sim, walk, drifted, extrinsic, step, rng,
                                        desc='demo bag')
    size = sum(f.stat().st_size for f in path.rglob('*') if f.is_file())
    return WalkBag(path, walk, start_ns, n_clouds, int(size))


def load_model(path: Path, scene: DemoScene, cfg: Config, seed: int,
               warmup_points: Optional[np.ndarray] = None) -> Any:
    """Stage 2: the exported model, refused unless trained on this map; ``cfg.preprocess``
    becomes the model's own (as ``localizer.build_localizer`` does); a few warm-up calls on
    ``warmup_points`` ``(N, 3)`` float32 (a scan in the sensor frame)."""
    from mesh_mcl_ros.model import ObservationModel

    model = ObservationModel.load(path, mesh_fingerprint=scene.building.mesh_map.fingerprints,
                                  seed=seed, mesh_map=(scene.building.mesh_map
                                                       if cfg.heading.verify else None))
    trained = getattr(model, 'config', None)
    if trained is not None:
        cfg.preprocess = dataclasses.replace(trained.preprocess)
    if warmup_points is not None:
        for _ in range(WARMUP_CALLS):
            model.predict(warmup_points)
    return model


def warmup_scan(scene: DemoScene, cfg: Config, rng: np.random.Generator) -> np.ndarray:
    """One preprocessed scan ``(num_points, 3)`` float32 at a sampled pose of the map."""
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator

    sim = LidarSimulator(scene.building.mesh_map, get_pattern(cfg.sensor), cfg.noise)
    return sim.scan(scene.building.sampler.sample(1, rng)[0], rng, cfg.preprocess)


class TruthSource:
    """Ground-truth oracle (``--oracle``): a MoG on the true LiDAR position of the cloud being
    processed (weight :data:`ORACLE_WEIGHT`, sigma :data:`ORACLE_SIGMA_M`) plus decoys.

    A plumbing check of the node, replay, listener and pictures without a trained model, not
    a localization result. The cloud's stamp comes from the localizer it is bound to
    (:meth:`bind`, called by the demo once the node exists).

    Args:
        stamps: ``(T,)`` seconds (bag time) of ``positions``.
        positions: ``(T, 3)`` true LiDAR positions in the map, metres.
        decoys: ``(D, 3)`` fixed wrong positions, metres.
    """

    def __init__(self, stamps: np.ndarray, positions: np.ndarray, decoys: np.ndarray) -> None:
        self.stamps = np.asarray(stamps, dtype=np.float64)
        self.positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        self.decoys = np.asarray(decoys, dtype=np.float64).reshape(-1, 3)
        self.clock: Callable[[], Optional[float]] = lambda: None
        self.calls = 0
        #: how the demo's summary names this source
        self.description = 'ground-truth oracle, no model: a plumbing check'

    def bind(self, localizer: Any) -> None:
        """Read the stamp of the cloud in process from ``localizer.current_stamp``."""
        self.clock = lambda: localizer.current_stamp

    def predict(self, points: np.ndarray) -> MoG:
        """MoG for a cloud ``(N, 3)`` (ignored but for its shape)."""
        if np.ndim(points) != 2 or np.shape(points)[1] != 3:
            raise InputError(f'points must be (N, 3), got {np.shape(points)}')
        self.calls += 1
        now = self.clock()
        i = 0 if now is None else int(np.argmin(np.abs(self.stamps - now)))
        means = np.vstack([self.positions[i], self.decoys])
        k = len(means)
        rest = (1.0 - ORACLE_WEIGHT) / max(k - 1, 1)
        weights = np.array([ORACLE_WEIGHT] + [rest] * (k - 1)) if k > 1 else np.ones(1)
        return MoG(means, np.full((k, 2), ORACLE_SIGMA_M), weights, ORACLE_BETA)


def truth_source(scene: DemoScene, bag: WalkBag, rng: np.random.Generator) -> TruthSource:
    """The oracle of ``bag``'s walk, with :data:`ORACLE_DECOYS` decoys on random floor
    points (at the sampler's mean sensor height)."""
    floor = scene.building.floor_points
    decoys = floor[rng.choice(len(floor), ORACLE_DECOYS, replace=False)].copy()
    decoys[:, 2] += scene.building.sampler.cfg.height_mean_m
    return TruthSource(bag.stamps_s(), bag.walk.poses[:, :3], decoys)


# ---------------------------------------------------------------------------------- records
@dataclass
class UpdateRecord:
    """One filter update scored against the ground truth (a row of ``updates.csv``).

    Attributes:
        t_s: seconds since the start of the bag.
        position: ``(3,)`` estimated base position; truth: ``(3,)`` true one (interpolated).
        error_m: 3-D distance between them.
    """

    index: int
    t_s: float
    stamp_ns: int
    position: np.ndarray
    yaw: float
    truth: np.ndarray
    error_m: float
    beta: float
    clusters: int
    converged: bool
    n_eff: float
    model_latency_ms: float
    #: |estimated - true| yaw, degrees (the heading the filter reports).
    heading_error_deg: float = float('nan')
    particles: Optional[np.ndarray] = field(default=None, repr=False)
    means: Optional[np.ndarray] = field(default=None, repr=False)


def interpolate_truth(stamps_s: np.ndarray, gt_stamps_s: np.ndarray,
                      gt_poses: np.ndarray) -> np.ndarray:
    """True positions ``(U, 3)`` at ``stamps_s`` ``(U,)`` from ground truth ``(T,)`` s,
    ``(T, 7)`` (linear; clamped at the ends)."""
    gt_stamps_s = np.asarray(gt_stamps_s, dtype=np.float64)
    return np.stack([np.interp(stamps_s, gt_stamps_s, gt_poses[:, i]) for i in range(3)], 1)


def _value(values: dict[str, str], key: str, default: float = float('nan')) -> float:
    try:
        return float(values.get(key, default))
    except (TypeError, ValueError):
        return default


def make_record(update: 'NodeUpdate', gt_stamps_s: np.ndarray, gt_poses: np.ndarray,
                start_ns: int) -> UpdateRecord:
    """Score one :class:`NodeUpdate` (the ground truth is the bag's ``/ground_truth``)."""
    stamp_s = update.stamp_ns / 1e9
    truth = interpolate_truth(np.array([stamp_s]), gt_stamps_s, gt_poses)[0]
    pos = np.asarray(update.pose[:3], dtype=np.float64)
    true_yaw = float(np.interp(stamp_s, np.asarray(gt_stamps_s, np.float64),
                               np.unwrap(geometry.yaw_of(gt_poses[:, 3:]))))
    yaw = float(geometry.yaw_of(update.pose[3:]))
    heading_error_deg = float(yaw_errors_deg(yaw, true_yaw))
    return UpdateRecord(
        index=update.index, t_s=(update.stamp_ns - start_ns) / 1e9, stamp_ns=update.stamp_ns,
        position=pos, yaw=yaw, truth=truth, heading_error_deg=heading_error_deg,
        error_m=float(np.linalg.norm(pos - truth)), beta=_value(update.values, 'beta'),
        clusters=int(_value(update.values, 'clusters', 0)),
        converged=update.values.get('converged') == 'true',
        n_eff=_value(update.values, 'n_eff'),
        model_latency_ms=_value(update.values, 'model_latency_ms'),
        particles=update.particles, means=update.means)


def format_record(rec: UpdateRecord) -> str:
    """The stdout line of one update."""
    return (f'update {rec.index:3d}  t {rec.t_s:6.1f} s  error {rec.error_m:6.2f} m  '
            f'beta {rec.beta:4.2f}  clusters {rec.clusters:2d}  '
            f'converged {"yes" if rec.converged else "no "}')


def summarize(records: list[UpdateRecord], fix_radius_m: float = FIX_RADIUS_M,
              tight_radius_m: float = TIGHT_RADIUS_M) -> dict[str, Any]:
    """Time to the first fix (first update within ``fix_radius_m``), Recall@fix / @tight
    after that fix and overall, mean and final error (m), converged share, median beta.

    Raises:
        InputError: no update at all (the node never localized).
    """
    from mesh_mcl_ros.metrics import recall_key, summarize_errors

    if not records:
        raise InputError('the node published no pose: no cloud reached the filter (see the '
                         'stage log above; is the bag empty or the odometry missing?)')
    errors = np.array([r.error_m for r in records])
    radii = (fix_radius_m, tight_radius_m)
    fixed = np.flatnonzero(errors <= fix_radius_m)
    first = int(fixed[0]) if len(fixed) else None
    overall = summarize_errors(errors, radii)
    out: dict[str, Any] = {
        'updates': len(records),
        'time_to_first_fix_s': records[first].t_s if first is not None else None,
        'updates_to_first_fix': first + 1 if first is not None else None,
        'fix_radius_m': fix_radius_m,
        f'{recall_key(fix_radius_m)}_overall': overall[recall_key(fix_radius_m)],
        f'{recall_key(tight_radius_m)}_overall': overall[recall_key(tight_radius_m)],
        'mean_error_m': overall['mean_error_m'],
        'final_error_m': float(errors[-1]),
        'converged_fraction': float(np.mean([r.converged for r in records])),
        'median_beta': float(np.nanmedian([r.beta for r in records])),
    }
    after = summarize_errors(errors[first:], radii) if first is not None else None
    for r in radii:
        key = recall_key(r)
        out[f'{key}_after_fix'] = after[key] if after else None
    out['mean_error_after_fix_m'] = after['mean_error_m'] if after else None
    out['median_error_after_fix_m'] = (float(np.median(errors[first:]))
                                       if first is not None else None)
    for r in REFINE_RADII_M:   # the registration's scale (issue 11)
        out[f'{recall_key(r)}_after_fix'] = (float(np.mean(errors[first:] <= r))
                                             if first is not None else None)
    heading = np.array([r.heading_error_deg for r in records])
    out['median_yaw_error_after_fix_deg'] = (
        float(np.nanmedian(heading[first:])) if first is not None else None)
    out['p90_yaw_error_after_fix_deg'] = (
        float(np.nanpercentile(heading[first:], 90)) if first is not None else None)
    out['median_heading_error_after_fix_deg'] = (
        float(np.nanmedian(heading[first:])) if first is not None else None)
    out['heading_within_10deg_after_fix'] = (
        float(np.mean(heading[first:] <= 10.0)) if first is not None else None)
    return out


CSV_FIELDS = ('update', 't_s', 'stamp_ns', 'x', 'y', 'z', 'yaw', 'truth_x', 'truth_y',
              'truth_z', 'error_m', 'beta', 'clusters', 'converged', 'n_eff',
              'model_latency_ms')


def write_csv(path: Path, records: list[UpdateRecord]) -> Path:
    """``updates.csv``: one row per update (:data:`CSV_FIELDS`; metres, seconds, radians)."""
    with Path(path).open('w', newline='') as f:
        w = csv.writer(f)
        w.writerow(CSV_FIELDS)
        for r in records:
            w.writerow([r.index, f'{r.t_s:.3f}', r.stamp_ns, *(f'{v:.4f}' for v in r.position),
                        f'{r.yaw:.4f}', *(f'{v:.4f}' for v in r.truth), f'{r.error_m:.4f}',
                        f'{r.beta:.4f}', r.clusters, int(r.converged), f'{r.n_eff:.1f}',
                        f'{r.model_latency_ms:.1f}'])
    return Path(path)


def format_summary(summary: dict[str, Any]) -> str:
    """The closing lines on stdout."""
    def m(v: Any, unit: str = '') -> str:
        return 'n/a' if v is None else (f'{v:.2f}{unit}' if isinstance(v, float) else str(v))

    def pct(v: Any) -> str:
        return 'n/a' if v is None else f'{100 * v:.0f} %'

    s = summary
    fix = 'never' if s['time_to_first_fix_s'] is None else \
        f'{s["time_to_first_fix_s"]:.1f} s (update {s["updates_to_first_fix"]})'
    return '\n'.join([
        f'summary ({s["source"]}, {s["updates"]} updates over a {s["walk_s"]:.0f} s walk):',
        f'  time to first fix (<= {s["fix_radius_m"]:g} m): {fix}',
        f'  Recall@1 m  after first fix {pct(s["recall@1_after_fix"])}, '
        f'overall {pct(s["recall@1_overall"])}',
        f'  Recall@0.5 m after first fix {pct(s["recall@0.5_after_fix"])}, '
        f'overall {pct(s["recall@0.5_overall"])}',
        f'  mean error {m(s["mean_error_m"], " m")} (after first fix '
        f'{m(s["mean_error_after_fix_m"], " m")}), final error {m(s["final_error_m"], " m")}',
        f'  Recall@0.25 m / 0.1 m after first fix {pct(s.get("recall@0.25_after_fix"))} / '
        f'{pct(s.get("recall@0.1_after_fix"))}, median error '
        f'{m(s.get("median_error_after_fix_m"), " m")}',
        f'  heading error after first fix: median '
        f'{m(s.get("median_heading_error_after_fix_deg"), " deg")}, within 10 deg '
        f'{pct(s.get("heading_within_10deg_after_fix"))}',
        f'  pictures and summary.json in {s["out"]}',
    ])


# ---------------------------------------------------------------------------------- run
@dataclass
class DemoResult:
    """Everything the demo produced (``summary`` is what ``summary.json`` holds)."""

    summary: dict[str, Any]
    records: list[UpdateRecord]
    files: dict[str, Path]
    scene: DemoScene
    bag: WalkBag


#: ``(scene, bag, rng) -> ObservationSource``: replaces the model (tests, ``--oracle``).
SourceFactory = Callable[[DemoScene, WalkBag, np.random.Generator], Any]


def run_demo(opts: DemoOptions, cfg: Optional[Config] = None,
             source_factory: Optional[SourceFactory] = None,
             stdout: Any = None) -> DemoResult:
    """All stages of the demo (module docstring); writes into ``opts.out``.

    Args:
        opts: the command-line options.
        cfg: the configuration (defaults when None); ``cfg.preprocess`` becomes the model's.
        source_factory: an observation source to use instead of the model file (the
            ``--oracle`` flag passes :func:`truth_source`).
        stdout: where the per-update lines and the summary go (``sys.stdout``).

    Raises:
        ModelFileError: no model file (the message names the training command) or a model
            trained for another mesh; InputError: bad options or no update at all.
    """
    from mesh_mcl_ros.plots import demo_plots
    from mesh_mcl_ros.ros.bag_io import read_poses, Topics
    from mesh_mcl_ros.ros.demo_run import localize_through_node

    opts.validate()
    if opts.oracle and source_factory is None:
        source_factory = truth_source
    cfg = cfg if cfg is not None else Config()
    stdout = stdout if stdout is not None else sys.stdout
    model_path = resolve_model(opts) if source_factory is None and not opts.no_model \
        else None
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    # independent streams: the walk does not depend on whether a model is warmed up
    walk_rng, warmup_rng, source_rng, filter_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(opts.seed).spawn(4))
    timings: dict[str, float] = {}
    t_start = time.perf_counter()

    with stage('world', timings):
        scene = build_scene(opts, cfg)
        log.info('map %s: %d floor points, storeys at z = %s m, V = %.0f m^3', scene.name,
                 len(scene.building.floor_points), np.round(scene.floor_heights, 2),
                 scene.building.volume_m3)
    model = None
    if model_path is not None:
        with stage('model', timings):
            model = load_model(model_path, scene, cfg, opts.seed,
                               warmup_scan(scene, cfg, warmup_rng))
    with stage('bag', timings):
        bag = simulate_walk_bag(scene, cfg, out / BAG_NAME, opts.walk_s, opts.cloud_rate_hz,
                                opts.odom_rate_hz, walk_rng)
        gt_stamps, gt_poses = read_poses(bag.path, Topics().ground_truth)
        log.info('bag %s: %d clouds, %.0f MB', bag.path, bag.n_clouds, bag.size_bytes / 1e6)
    if model is not None:
        source, source_name = model, f'model {model_path}'
    elif source_factory is not None:
        source = source_factory(scene, bag, source_rng)
        source_name = getattr(source, 'description', type(source).__name__)
    else:       # no model: the node seeds from the single-scan search (locate.seed_filter)
        source, source_name = None, NO_MODEL_SOURCE
    cfg.node.mesh_file = str(opts.mesh or opts.world or DEFAULT_WORLD)
    cfg.node.model_file = str(model_path or '')

    def on_update(update: 'NodeUpdate') -> None:
        rec = make_record(update, gt_stamps, gt_poses, bag.start_ns)
        print(format_record(rec), file=stdout, flush=True)

    with stage('localize', timings):
        run = localize_through_node(
            bag.path, cfg, source, scene.building, filter_rng,
            replay_rate=opts.replay_rate,
            domain_id=opts.domain_id if opts.domain_id is not None else default_domain_id(),
            on_update=on_update)
        records = [make_record(u, gt_stamps, gt_poses, bag.start_ns) for u in run.updates]

    with stage('summary', timings):
        summary = summarize(records)
        summary.update({
            'source': source_name, 'map': scene.name, 'as_built': opts.as_built,
            'seed': opts.seed, 'walk_s': opts.walk_s, 'out': str(out),
            'bag': {'path': str(bag.path), 'clouds': bag.n_clouds,
                    'size_mb': round(bag.size_bytes / 1e6, 1),
                    'cloud_rate_hz': opts.cloud_rate_hz, 'odom_rate_hz': opts.odom_rate_hz},
            'replay_rate': opts.replay_rate, 'node': run.node_diagnostics,
            'replay_published': run.published, 'listener_missed': run.missed,
        })
        files = {'csv': write_csv(out / 'updates.csv', records)}
        cfg.dump(out / 'config.yaml')
        files['config'] = out / 'config.yaml'

    with stage('pictures', timings):
        files.update(demo_plots.write_demo_pictures(
            out, scene.map_mesh, scene.building.floor_points, scene.floor_heights,
            demo_plots.frames_of(records, run.initial_particles,
                                 interpolate_truth(np.array([bag.start_ns / 1e9]), gt_stamps,
                                                   gt_poses)[0]),
            truth_path=gt_poses[:, :3],
            truth_t=gt_stamps - bag.start_ns / 1e9,
            max_gif_frames=QUICK_GIF_FRAMES if opts.quick else GIF_FRAMES,
            strip_frames=STRIP_FRAMES, fix_radius_m=FIX_RADIUS_M, tight_radius_m=TIGHT_RADIUS_M,
            grid_spacing_m=cfg.floors.grid_spacing_m))

    timings['total'] = time.perf_counter() - t_start
    summary['stage_s'] = {k: round(v, 2) for k, v in timings.items()}
    summary['files'] = {k: str(v) for k, v in files.items()}
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    files['summary'] = out / 'summary.json'
    print(format_summary(summary), file=stdout, flush=True)
    print(f'[demo] total: {timings["total"]:.1f} s', file=sys.stderr, flush=True)
    return DemoResult(summary, records, files, scene, bag)
