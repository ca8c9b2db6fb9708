"""``mesh-mcl simulate-bag`` and ``mesh-mcl localize-bag`` end to end (tiny sizes).

simulate-bag: the clouds are the XT32 pattern ray-cast at the ground-truth LiDAR pose (points
moved into the map lie on the mesh), odometry follows the ground truth, all three formats.
localize-bag: the default core factory (mesh + exported model, fingerprint check, the model's
preprocessing) on a bag of real hall scans, with an untrained tiny exported model: the run is
reproducible, writes TUM + metrics, and a model made for another mesh is refused.
"""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d

from mesh_mcl_ros import geometry
from mesh_mcl_ros.cli import main
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.ros import bag_io, pointcloud2 as pc2
from mesh_mcl_ros.ros.readers import odometry_from_msg, stamp_ns

TOPICS = bag_io.Topics()


def _hall_building(cfg: Config):
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.worlds import build_world

    return Building.from_mesh(build_world('hall'), cfg)


def test_simulate_bag_writes_a_consistent_walk(tmp_path):
    out = tmp_path / 'walk.bag'                     # ROS 1, the Hilti 2022 format
    assert main(['simulate-bag', '--world', 'hall', '--out', str(out), '--format', 'ros1',
                 '--duration', '1.0', '--seed', '3', '--tf']) == 0
    with bag_io.BagReader(out) as bag:
        n = bag.count(TOPICS.odom)                            # 1 s at 50 Hz, ends included
        assert n in (50, 51) and bag.count(TOPICS.points) == (n + 4) // 5   # 10 Hz
        assert bag.count(TOPICS.ground_truth) == n and bag.count(TOPICS.tf) == n
        clouds = [m.msg for m in bag.messages([TOPICS.points])]
        odom = [odometry_from_msg(m.msg) for m in bag.messages([TOPICS.odom])]
    gt_t, gt = bag_io.read_poses(out, TOPICS.ground_truth)
    mesh = _hall_building(Config()).mesh_map.to_trimesh()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    for msg in clouds[::3]:
        assert msg.header.frame_id == 'lidar' and msg.point_step == pc2.XT32_POINT_STEP
        rec = pc2.read_points(msg)
        assert len(rec) > 30_000 and set(np.unique(rec['ring'])) <= set(range(32))
        t = stamp_ns(msg.header.stamp) / 1e9
        assert np.all((rec['timestamp'] >= t - 1e-6) & (rec['timestamp'] < t + 0.1))
        i = int(np.argmin(np.abs(gt_t - t)))
        world = geometry.transform_points(gt[i], pc2.read_xyz(msg))  # identity extrinsic
        dist = scene.compute_distance(o3d.core.Tensor(world.astype(np.float32))).numpy()
        assert np.quantile(dist, 0.95) < 0.1                 # range noise 2 cm
    # odometry starts at the identity and follows the ground truth with small drift
    np.testing.assert_allclose(odom[0][1], geometry.IDENTITY, atol=1e-9)
    moved_gt = geometry.relative(gt[0], gt[-1])[:3]
    moved_odom = odom[-1][1][:3]
    assert np.linalg.norm(moved_gt) > 0.2
    assert np.linalg.norm(moved_gt - moved_odom) < 0.1 * np.linalg.norm(moved_gt) + 0.05


def test_simulate_bag_as_built_and_sqlite(tmp_path):
    """sqlite3 and a heavy as-built world (the writer's three formats: test_bag_io)."""
    out = tmp_path / 'walk_db'
    assert main(['simulate-bag', '--world', 'hall', '--out', str(out), '--format', 'sqlite3',
                 '--duration', '0.3', '--as-built', 'heavy']) == 0
    assert bag_io.format_of(out) == 'sqlite3'
    with bag_io.BagReader(out) as bag:
        assert bag.count(TOPICS.points) in (3, 4) and TOPICS.tf not in bag.topics
    assert main(['simulate-bag', '--world', 'hall', '--out', str(out)]) == 1   # exists


# ---------------------------------------------------------------------------- localize-bag
def _tiny_model(path, building, cfg: Config):
    from mesh_mcl_ros.model import build_metadata, build_model, export_model

    meta = build_metadata(cfg, building.mesh_map.fingerprint, building.volume_m3,
                          building.mesh_map.bounds.mean(0).tolist(), 10.0)
    export_model(build_model(cfg.model), path, meta)


def _tiny_config() -> Config:
    cfg = Config()
    cfg.override(['model.sa_npoints=[64, 16, 4]', 'model.sa_nsamples=[8, 8, 8]',
                  'model.sa_mlps=[[8, 8, 16], [16, 16, 32], [32, 32, 32]]',
                  'model.global_mlp=[32, 32]', 'model.d_model=32', 'model.num_heads=2',
                  'model.num_layers=1', 'model.dim_feedforward=64', 'model.num_points=256',
                  'preprocess.num_points=256'])
    return cfg


def _standing_bag(path, building, cfg: Config, seconds: float = 1.5):
    """Real hall scans from one pose, odometry standing still."""
    from mesh_mcl_ros.ros.sim_clouds import xt32_cloud
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator

    rng = np.random.default_rng(0)
    sim = LidarSimulator(building.mesh_map, get_pattern(cfg.sensor, full=True), cfg.noise)
    pose = building.sampler.sample(1, rng)[0]
    with bag_io.BagWriter(path, 'mcap') as bag:
        for k in range(int(seconds * 50)):
            t = 1_000_000_000 * 100 + k * 20_000_000
            bag.write_odometry(TOPICS.odom, t, 'odom', 'base_link', geometry.IDENTITY)
            bag.write_pose(TOPICS.ground_truth, t, 'map', pose)
            if k % 5 == 0:
                bag.write_cloud(TOPICS.points, t, 'lidar', xt32_cloud(sim, pose, t / 1e9, rng))


def test_localize_bag_cli_default_factory(tmp_path, capsys):
    cfg = _tiny_config()
    building = _hall_building(cfg)
    _tiny_model(tmp_path / 'tiny.pt', building, cfg)
    _standing_bag(tmp_path / 'bag', building, cfg)
    args = ['localize-bag', str(tmp_path / 'bag'), '--model', str(tmp_path / 'tiny.pt'),
            '--mesh', 'hall', '--json', '--set', 'filter.num_particles=200',
            'filter.dbscan_min_samples=20']
    runs = []
    for k in range(2):
        assert main(args + ['--out', str(tmp_path / f'out{k}')]) == 0
        runs.append(json.loads(capsys.readouterr().out))
    a, b = runs
    assert a['updates'] == 2 and a['counters']['clouds'] == 15      # still: 1 Hz updates
    assert a['counters']['rate_limited'] == 13 and a['counters']['dropped_no_odom'] == 0
    assert set(a['metrics']) >= {'recall@4', 'recall@2', 'recall@1', 'recall@0.5',
                                 'mean_error_m'} and a['metrics']['scored'] == 2
    assert a['metrics'] == b['metrics']                              # reproducible
    lines = (tmp_path / 'out0' / 'estimate.tum').read_text().split('\n')
    assert len([ln for ln in lines if ln and not ln.startswith('#')]) == 2
    assert (tmp_path / 'out0' / 'estimate.tum').read_text() == \
        (tmp_path / 'out1' / 'estimate.tum').read_text()
    used = Config.load(tmp_path / 'out0' / 'config.yaml')
    assert used.preprocess.num_points == 256                         # the model's own
    # a --gt that cannot be read is refused before the bag is localized (nothing written)
    assert main(args + ['--out', str(tmp_path / 'gt'), '--gt', str(tmp_path / 'no.tum')]) == 1
    assert 'no.tum does not exist' in capsys.readouterr().err
    assert not (tmp_path / 'gt' / 'estimate.tum').exists()
    # a model trained for another mesh is refused
    err = main(['localize-bag', str(tmp_path / 'bag'), '--model', str(tmp_path / 'tiny.pt'),
                '--mesh', 'apartment', '--out', str(tmp_path / 'o')])
    assert err == 1 and 'trained for mesh' in capsys.readouterr().err


def _standing_bag_with_a_tiny_model(tmp_path, steps: int, odom_kept, cloud_at,
                                    cloud_stamp=lambda t: t) -> None:
    """``tmp_path / 'bag'``: identity odometry every 20 ms of the ``steps`` for which
    ``odom_kept(k)``, an XT32 cloud of one standing pose in the hall where ``cloud_at(k)``,
    stamped ``cloud_stamp(t)`` ns (logged at ``t``); ``tmp_path / 'tiny.pt'``: a tiny model."""
    from mesh_mcl_ros.ros.sim_clouds import xt32_cloud
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator

    cfg = _tiny_config()
    building = _hall_building(cfg)
    _tiny_model(tmp_path / 'tiny.pt', building, cfg)
    rng = np.random.default_rng(0)
    sim = LidarSimulator(building.mesh_map, get_pattern(cfg.sensor, full=True), cfg.noise)
    pose = building.sampler.sample(1, rng)[0]
    with bag_io.BagWriter(tmp_path / 'bag', 'mcap') as bag:
        for k in range(steps):
            t = 1_000_000_000 * 100 + k * 20_000_000
            if odom_kept(k):
                bag.write_odometry(TOPICS.odom, t, 'odom', 'base_link', geometry.IDENTITY)
            if cloud_at(k):
                stamp = cloud_stamp(t)
                bag.write_cloud(TOPICS.points, stamp, 'lidar',
                                xt32_cloud(sim, pose, stamp / 1e9, rng), log_time_ns=t)


def test_localize_bag_says_why_nothing_happened(tmp_path, capsys, caplog):
    """Odometry on a simulated clock (100 s ...) never covers clouds stamped in 2020: no
    update, so the command says why (counts and both time ranges) and exits non-zero."""
    _standing_bag_with_a_tiny_model(
        tmp_path, 50, lambda k: True, lambda k: k % 10 == 0,
        lambda t: 1_600_000_000_000_000_000 + (t - 100_000_000_000))
    code = main(['localize-bag', str(tmp_path / 'bag'), '--model', str(tmp_path / 'tiny.pt'),
                 '--mesh', 'hall', '--json', '--out', str(tmp_path / 'out')])
    assert code == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary['updates'] == 0 and summary['counters']['dropped_no_odom'] == 5
    why = summary['dropped']
    assert '5 without odometry' in why and '1600000000.000' in why and '100.000' in why
    assert 'no cloud updated the filter' in caplog.text


def test_localize_bag_drops_the_clouds_inside_a_gap_of_the_odometry(tmp_path, capsys):
    """1.4 s of the odometry lost from the bag: the seven clouds stamped inside the gap are
    dropped and named (``node.odom_max_gap_s``), the others update."""
    _standing_bag_with_a_tiny_model(tmp_path, 160, lambda k: not 40 < k < 110,
                                    lambda k: k % 10 == 5)
    assert main(['localize-bag', str(tmp_path / 'bag'), '--model', str(tmp_path / 'tiny.pt'),
                 '--mesh', 'hall', '--json', '--out', str(tmp_path / 'out'),
                 '--set', 'node.max_update_rate_hz=100', 'node.nomotion_update_rate_hz=100']) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary['counters']['dropped_odom_gap'] == 7          # k = 45, 55, ..., 105
    assert summary['counters']['dropped_no_odom'] == 0
    assert summary['updates'] == 16 - 7
    assert '7 inside a gap of the odometry' in summary['dropped']


def test_localize_bag_without_a_model_is_seeded_by_the_search(tmp_path, capsys):
    """No ``--model``: the first cloud's single-scan search in the mesh seeds the filter
    (``locate.seed_filter=auto``), the map likelihood alone weighs it."""
    cfg = Config()
    building = _hall_building(cfg)
    _standing_bag(tmp_path / 'bag', building, cfg)
    assert main(['localize-bag', str(tmp_path / 'bag'), '--mesh', 'hall', '--json',
                 '--out', str(tmp_path / 'out'), '--set', 'filter.num_particles=300',
                 'filter.dbscan_min_samples=20']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['updates'] == 2 and out['seeds'] == 1
    assert out['metrics']['recall@0.5'] == 1.0 and out['metrics']['mean_error_m'] < 0.1
    assert out['model_latency_ms_p50'] < 1.0                 # no model ran
