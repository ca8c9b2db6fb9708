"""ScanContext and random baselines, and the source factory."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from mesh_mcl_ros import geometry
from mesh_mcl_ros.baselines import (make_source, RandomBaseline, scan_context,
                                    scan_context_distance, ScanContextBaseline,
                                    ScanContextParams)
from mesh_mcl_ros.baselines.scancontext import ring_key, shift_distances
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError, InputError
from mesh_mcl_ros.filter import ObservationSource, place_estimate

P = ScanContextParams()   # 20 rings x 60 sectors, 20 m: rings 1 m wide, sectors 6 deg


def polar(r: float, deg: float, z: float) -> list[float]:
    return [r * np.cos(np.deg2rad(deg)), r * np.sin(np.deg2rad(deg)), z]


def test_descriptor_equals_hand_computed_bins():
    pts = np.array([
        polar(0.5, 3.0, 0.1),      # ring 0, sector 0: z + 2 = 2.1
        polar(0.7, 4.0, -0.5),     # same bin, lower: the max stays 2.1
        polar(5.5, 93.0, 1.0),     # ring ceil(5.5) - 1 = 5, sector ceil(15.5) - 1 = 15: 3.0
        polar(19.9, 357.0, -1.0),  # ring 19, sector 59: 1.0
        polar(2.5, 183.0, -3.0),   # ring 2, sector 30: -1.0 (below -2 m stays negative)
        polar(12.0, 0.0, 0.0),     # azimuth 0 -> sector 0 (ceil clamps to 1), ring 11: 2.0
        polar(25.0, 45.0, 0.0),    # beyond 20 m: ignored
    ])
    expected = np.zeros((20, 60))
    expected[0, 0] = 2.1
    expected[5, 15] = 3.0
    expected[19, 59] = 1.0
    expected[2, 30] = -1.0
    expected[11, 0] = 2.0
    np.testing.assert_allclose(scan_context(pts), expected, atol=1e-12)
    np.testing.assert_allclose(ring_key(expected)[[0, 5]], [2.1 / 60, 3.0 / 60])
    with pytest.raises(InputError):
        scan_context(np.zeros((4, 2)))


def _structured_cloud(rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """Points at mid-sector azimuths and mid-ring ranges (away from bin edges)."""
    sector = rng.integers(0, 60, n)
    ring = rng.integers(0, 20, n)
    deg = (sector + 0.5 + rng.uniform(-0.3, 0.3, n)) * 6.0
    r = ring + 0.5 + rng.uniform(-0.3, 0.3, n)
    z = rng.uniform(-1.0, 3.0, n) + 0.1 * sector   # heights that differ between sectors
    return np.array([polar(a, b, c) for a, b, c in zip(r, deg, z)])


@pytest.mark.parametrize('k', [7, 45])
def test_yawed_copy_matches_at_the_right_shift(rng, k):
    cloud = _structured_cloud(rng)
    yawed = geometry.transform_points(
        geometry.make_pose([0, 0, 0], geometry.quat_from_yaw(np.deg2rad(6.0 * k))), cloud)
    a, b = scan_context(cloud), scan_context(yawed)
    dist, shift = scan_context_distance(b, a)
    assert shift == k and dist < 1e-9
    # shifted by one column less, the match degrades
    assert shift_distances(b, a[None])[0, k - 1] > 0.01
    other = scan_context(_structured_cloud(np.random.default_rng(99)))
    assert scan_context_distance(b, other)[0] > 0.05


def _dist_direct_sc(sc1: np.ndarray, sc2: np.ndarray) -> float:
    """Line-by-line port of gisbi-kim's ``SCManager::distDirectSC``."""
    num_eff_cols, total = 0, 0.0
    for col in range(sc1.shape[1]):
        a, b = sc1[:, col], sc2[:, col]
        if np.linalg.norm(a) == 0 or np.linalg.norm(b) == 0:
            continue
        total += a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
        num_eff_cols += 1
    return 1.0 - total / num_eff_cols if num_eff_cols else np.inf


def test_shift_distances_equal_the_reference_loops(rng):
    query = scan_context(_structured_cloud(rng, 800))
    cands = np.stack([scan_context(_structured_cloud(rng, 800)) for _ in range(3)])
    cands[1][:, 5:20] = 0.0                       # empty sectors
    got = shift_distances(query, cands)
    for c in range(3):
        for shift in range(60):
            ref = _dist_direct_sc(query, np.roll(cands[c], shift, axis=1))   # circshift
            assert got[c, shift] == pytest.approx(ref, abs=1e-12)


def test_empty_columns_are_not_compared():
    a = np.zeros((20, 60))
    b = np.zeros((20, 60))
    a[:, 0] = np.arange(20)
    b[:, 0] = np.arange(20) * 3.0      # parallel column: cosine 1
    b[:, 1] = 5.0                      # empty in a: ignored, as in distDirectSC
    assert scan_context_distance(a, b) == (pytest.approx(0.0, abs=1e-12), 0)
    assert shift_distances(a, np.zeros((1, 20, 60)))[0, 0] == np.inf


def test_database_retrieval_and_mog():
    rng = np.random.default_rng(5)
    clouds = [_structured_cloud(rng, 1500) for _ in range(40)]
    poses = geometry.make_pose(rng.uniform(0, 30, (40, 3)), np.tile([0, 0, 0, 1.0], (40, 1)))
    db = ScanContextBaseline.from_scans(poses, clouds, P)
    query = geometry.transform_points(
        geometry.make_pose([0, 0, 0], geometry.quat_from_yaw(np.deg2rad(6.0 * 11))), clouds[17])
    match = db.query(query)
    assert match.indices[0] == 17 and match.shifts[0] == 11 and match.distances[0] < 1e-9
    assert len(match.indices) == P.candidates and np.all(np.diff(match.distances) >= 0)
    mog = db.predict(query)
    np.testing.assert_allclose(mog.means, poses[match.indices[:5], :3])
    np.testing.assert_allclose(mog.sigmas, 0.5)
    np.testing.assert_allclose(mog.weights, 0.2)
    assert mog.beta == 1.0
    np.testing.assert_allclose(db.best_position(query), poses[17, :3])
    np.testing.assert_allclose(place_estimate(db, query, mog), poses[17, :3])
    assert isinstance(db, ObservationSource)
    assert mog.yaws is None and mog.groups is None     # the paper's position-only MoG


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def test_a_match_gives_the_query_the_yaw_of_its_column_shift():
    """Database scan j taken at yaw psi_j; the query, its points turned by +66 deg (11
    sectors), is the same place seen by a sensor turned by -66 deg: yaw psi_j - 66 deg."""
    rng = np.random.default_rng(5)
    clouds = [_structured_cloud(rng, 1500) for _ in range(40)]
    db_yaw = rng.uniform(-np.pi, np.pi, 40)
    poses = geometry.make_pose(rng.uniform(0, 30, (40, 3)), geometry.quat_from_yaw(db_yaw))
    params = ScanContextParams(heading=True, yaw_sigma_deg=10.0)
    db = ScanContextBaseline.from_scans(poses, clouds, params)
    query = geometry.transform_points(
        geometry.make_pose([0, 0, 0], geometry.quat_from_yaw(np.deg2rad(66.0))), clouds[17])
    match = db.query(query)
    assert match.indices[0] == 17 and match.shifts[0] == 11
    assert abs(_wrap(match.yaws[0] - (db_yaw[17] - np.deg2rad(66.0)))) < 1e-9
    mog = db.predict(query)
    np.testing.assert_allclose(mog.yaws, match.yaws[:5])
    np.testing.assert_array_equal(mog.groups, np.arange(5))
    assert mog.yaw_sigma == pytest.approx(np.deg2rad(10.0)) and mog.uses_heading
    np.testing.assert_allclose(mog.weights, 0.2)      # no map given: nothing re-weights
    assert abs(_wrap(mog.heading_estimate() - match.yaws[0])) < 1e-9
    np.testing.assert_allclose(db.best_position(query), poses[17, :3])
    with pytest.raises(InputError, match='yaws'):
        ScanContextBaseline(poses[:, :3], db.descriptors, params)


def test_random_baseline_draws_distinct_pool_positions(rng):
    pool = rng.uniform(0, 50, (20, 3))
    base = RandomBaseline(pool, rng, top_k=5, sigma_m=0.5)
    hits = np.zeros(20)
    for _ in range(2000):
        mog = base.predict(np.zeros((10, 3), np.float32))
        idx = [int(np.flatnonzero(np.all(pool == m, axis=1))[0]) for m in mog.means]
        assert len(set(idx)) == 5
        hits[idx] += 1
    np.testing.assert_allclose(mog.sigmas, 0.5)
    np.testing.assert_allclose(mog.weights, 0.2)
    # uniform: each pool pose in 5/20 of the draws
    np.testing.assert_allclose(hits / 2000, 0.25, atol=0.04)


# ---------------------------------------------------------------------- on a simulated building
def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo).apply_translation((lo + hi) / 2)


@pytest.fixture(scope='module')
def small_building():
    """A 14 m x 9 m room, 3 m high, with an inner wall and two pillars (not symmetric)."""
    from mesh_mcl_ros.mesh import Building

    parts = [_box((-0.2, -0.2, -0.2), (14.2, 9.2, 0)), _box((-0.2, -0.2, 3), (14.2, 9.2, 3.2)),
             _box((-0.2, -0.2, 0), (0, 9.2, 3)), _box((14, -0.2, 0), (14.2, 9.2, 3)),
             _box((0, -0.2, 0), (14, 0, 3)), _box((0, 9, 0), (14, 9.2, 3)),
             _box((6, 0, 0), (6.2, 5, 3)), _box((3, 6.5, 0), (3.6, 7.1, 3)),
             _box((10, 2, 0), (11, 2.4, 3))]
    cfg = Config()
    cfg.sensor.sim_azimuth_steps = 180
    cfg.preprocess.num_points = 1024
    return Building.from_mesh(trimesh.util.concatenate(parts), cfg), cfg


def test_factory_builds_baselines_that_localize_in_the_building(small_building):
    building, cfg = small_building
    cfg.eval.scancontext_db_size = 80
    rng = np.random.default_rng(0)
    sc = make_source('scancontext', cfg, building, rng=rng, progress=False)
    assert isinstance(sc, ScanContextBaseline) and len(sc) == 80
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator

    sim = LidarSimulator(building.mesh_map, get_pattern(cfg.sensor), cfg.noise)
    # queries at database poses, yawed by a whole number of sectors: found again, and with
    # the heading of the query (eval.scancontext_heading, on by default; checked on the map)
    assert sc.params.heading and sc.mesh_map is building.mesh_map
    errors, yaw_errors = [], []
    for i in range(0, 80, 8):
        yaw = rng.integers(60) * np.deg2rad(6.0)
        pose = geometry.make_pose(sc.positions[i], geometry.quat_from_yaw(yaw))
        scan = sim.scan(pose, rng, cfg.preprocess)
        errors.append(np.linalg.norm(sc.best_position(scan) - sc.positions[i]))
        yaw_errors.append(abs(_wrap(sc.predict(scan).heading_estimate() - yaw)))
    assert np.median(errors) < 0.5
    assert np.median(yaw_errors) < np.deg2rad(4.0)
    cfg.eval.scancontext_heading = False
    paper = make_source('scancontext', cfg, building, rng=np.random.default_rng(0),
                        progress=False)
    assert paper.predict(scan).yaws is None and paper.mesh_map is None
    rnd = make_source('random', cfg, building, rng=rng)
    mog = rnd.predict(scan)
    assert isinstance(rnd, RandomBaseline) and mog.num_components == 5
    floor_xy = building.floor_points[:, :2]
    assert np.all((mog.means[:, :2] >= floor_xy.min(0)) & (mog.means[:, :2] <= floor_xy.max(0)))


def test_database_redraws_a_pose_that_sees_nothing_in_range(small_building):
    """A sampled floor point inside a small closed element (BIM models have them: shafts,
    cupboards) sees every surface nearer than preprocess.min_range_m; the database draws that
    pose anew instead of failing (the FZK-Haus evaluation stopped at such a pose)."""
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator

    building, cfg = small_building
    inside, redraw = [3.3, 6.8, 1.0], [2.0, 2.0, 0.7]       # in the 0.6 m pillar / the room

    class Sampler:
        calls = 0

        def sample(self, n, rng):
            Sampler.calls += 1
            pos = [[1.5, 1.5, 0.7], inside, [8.0, 7.0, 0.7], [12.0, 4.0, 0.7]][:n] \
                if Sampler.calls == 1 else [redraw] * n
            return np.array([geometry.make_pose(p, geometry.quat_from_yaw(0.0)) for p in pos])

    sim = LidarSimulator(building.mesh_map, get_pattern(cfg.sensor), cfg.noise)
    with pytest.raises(InputError):
        sim.scan(geometry.make_pose(inside, geometry.quat_from_yaw(0.0)), np.random.default_rng(0),
                 cfg.preprocess)
    cfg.eval.scancontext_db_size = 4
    db = ScanContextBaseline.build(Sampler(), sim, cfg.preprocess, cfg.eval,
                                   np.random.default_rng(0), progress=False)
    assert len(db) == 4 and Sampler.calls == 2
    np.testing.assert_allclose(db.positions[1], redraw)
    kept = [[1.5, 1.5, 0.7], [8.0, 7.0, 0.7], [12.0, 4.0, 0.7]]
    np.testing.assert_allclose(db.positions[[0, 2, 3]], kept)


def test_factory_rejects_bad_requests():
    cfg = Config()
    with pytest.raises(ConfigError, match='unknown observation source'):
        make_source('icp', cfg)
    with pytest.raises(ConfigError, match='building'):
        make_source('random', cfg)
    with pytest.raises(ConfigError, match='model_path'):
        make_source('decoder', cfg)


#: A tiny network (seconds to build and script), as in test_evaluate_cli.
TINY_MODEL = [
    'model.num_points=256', 'model.sa_npoints=[64, 32, 8]', 'model.sa_nsamples=[8, 8, 8]',
    'model.sa_mlps=[[16, 16], [16, 32], [32, 32]]', 'model.global_mlp=[32]',
    'model.d_model=32', 'model.num_heads=2', 'model.num_layers=1',
    'model.dim_feedforward=32', 'model.inference_precision=fp32',
]


def _export_tiny(path, mesh_map, confidence: bool):
    torch = pytest.importorskip('torch')
    from mesh_mcl_ros.model import build_metadata, build_model, export_model

    cfg = Config().override(TINY_MODEL + [f'model.confidence={str(confidence).lower()}'])
    torch.manual_seed(0)
    net = build_model(cfg.model)
    center = mesh_map.bounds.mean(axis=0)
    scale = float(np.ptp(mesh_map.bounds, axis=0).max() / 2)
    net.set_normalization(torch.as_tensor(center), scale)
    from mesh_mcl_ros.walls import mesh_wall_histogram

    meta = build_metadata(cfg, mesh_map.fingerprint, 300.0, list(center), scale, None,
                          mesh_wall_histogram(mesh_map.vertices, mesh_map.faces))
    return export_model(net.eval(), path, meta)


def test_factory_loads_an_exported_model(small_building, tmp_path):
    from mesh_mcl_ros.errors import ModelFileError
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
    from mesh_mcl_ros.mesh import MeshMap

    building, cfg = small_building
    conf = _export_tiny(tmp_path / 'conf.pt', building.mesh_map, True)
    model = make_source('decoder_conf', cfg, building, model_path=conf)
    sim = LidarSimulator(building.mesh_map, get_pattern(cfg.sensor), cfg.noise)
    scan = sim.scan(building.sampler.sample(1, np.random.default_rng(1))[0],
                    np.random.default_rng(2), cfg.preprocess)
    mog = model.predict(scan)
    # five components per candidate heading (4 for the Manhattan building)
    assert mog.means.shape == (20, 3) and 0.0 <= mog.beta <= 1.0
    assert mog.yaws is not None and len(np.unique(np.round(mog.yaws, 6))) == 4
    assert isinstance(model, ObservationSource)

    class Elsewhere:
        mesh_map = MeshMap.from_trimesh(_box((0, 0, 0), (1, 1, 1)))

    with pytest.raises(ModelFileError, match='trained for mesh'):
        make_source('decoder_conf', cfg, Elsewhere(), model_path=conf)


def test_factory_checks_the_model_kind(monkeypatch):
    pytest.importorskip('torch')
    from mesh_mcl_ros.errors import ModelFileError
    from mesh_mcl_ros.model import observation

    class Stub:
        def __init__(self, head, confidence):
            self.metadata = {'head': head, 'confidence': confidence}

    loaded = {}
    monkeypatch.setattr(observation.ObservationModel, 'load',
                        classmethod(lambda cls, path, mesh_fingerprint=None, mesh_map=None:
                                    loaded[path]))
    loaded.update(plain=Stub('decoder', False), conf=Stub('decoder', True),
                  diff=Stub('diffusion', False))
    cfg = Config()
    assert make_source('decoder', cfg, model_path='plain') is loaded['plain']
    assert make_source('decoder', cfg, model_path='conf') is loaded['conf']
    assert make_source('diffusion', cfg, model_path='diff') is loaded['diff']
    with pytest.raises(ModelFileError, match='confidence'):
        make_source('decoder_conf', cfg, model_path='plain')
    with pytest.raises(ModelFileError, match='"diffusion" model'):
        make_source('diffusion', cfg, model_path='conf')
    with pytest.raises(ModelFileError, match='"decoder" model'):
        make_source('decoder', cfg, model_path='diff')
