"""Single-scan global localization (``mesh_mcl_ros.locate``, ``mesh-mcl locate``), the scan
file reader, the Poisson mesh of a scan, and the same on the real PCL room scans."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from mesh_mcl_ros import geometry
from mesh_mcl_ros.bench.locate import pcl_reference_pose, pose_error
from mesh_mcl_ros.cli import main
from mesh_mcl_ros.config import ASSETS_DIR, Config
from mesh_mcl_ros.errors import ConfigError, InputError, NoFloorError
from mesh_mcl_ros.lidar.scan_files import read_scan
from mesh_mcl_ros.locate import Hypothesis, locate, LocateResult, seed_poses
from mesh_mcl_ros.mesh.reconstruct import mesh_from_scan
from mesh_mcl_ros.mesh.scene import MeshMap
from mesh_mcl_ros.model.heading import correlate, equalize
from mesh_mcl_ros.walls import NUM_BINS, smooth_circular
from meshes import l_room, scan_at

#: A pose on the apartment's upper storey (x, y, z of the sensor, yaw): found by the search
#: without a model and with the shipped one.
APARTMENT_POSE = (np.array([3.1, 2.4, 3.65]), np.radians(37.0))


@pytest.fixture(scope='module')
def apartment():
    from mesh_mcl_ros.worlds import load_building_mesh
    mesh = load_building_mesh('apartment')
    return mesh, MeshMap(mesh.vertices, mesh.faces)


def _errors(pose, position, yaw):
    ref = geometry.make_pose(position, geometry.quat_from_yaw(np.float64(yaw)))
    return (float(np.linalg.norm(pose[:3] - ref[:3])),
            float(np.degrees(geometry.angle_between(pose[3:], ref[3:]))))


def test_equalize_ignores_a_background_of_walls_in_every_direction():
    """A scanned mesh has vertical faces in every direction (8 % of the highest lobe here,
    as the PCL room's Poisson mesh): the wall lobes at 10 and 100 degrees must still decide
    the heading. Before the background was subtracted every bin was scaled to 1 and the
    correlation peaked anywhere."""
    raw = np.full(NUM_BINS, 0.08)
    raw[10] += 1.0
    raw[100] += 0.6
    mesh_hist = smooth_circular(raw)
    eq = equalize(mesh_hist)
    assert eq[10] > 20 * np.median(eq) and eq[100] > 20 * np.median(eq)
    scan = np.zeros(NUM_BINS)
    scan[(10 - 30) % NUM_BINS] = 1.0          # the same walls seen from a sensor at yaw 30
    scan[(100 - 30) % NUM_BINS] = 0.5
    c = correlate(eq, smooth_circular(scan))
    assert int(np.argmax(c)) % 90 == 30


def test_locate_without_a_model_finds_a_scan_in_the_apartment(apartment):
    mesh, mesh_map = apartment
    position, yaw = APARTMENT_POSE
    points = scan_at(mesh_map, position, yaw, np.random.default_rng(3))
    result = locate(points, mesh_map, Config(), seed=0)
    assert result.source == 'map' and result.candidates > 10_000
    assert not result.heading_fallback
    err_m, err_deg = _errors(result.best.pose, position, yaw)
    assert result.best.accepted
    assert err_m < 0.05 and err_deg < 0.5
    assert result.heading_source == 'walls' and not result.ambiguous


def test_locate_with_the_shipped_model_searches_round_its_mog(apartment):
    from mesh_mcl_ros.model.observation import ObservationModel
    mesh, mesh_map = apartment
    model = ObservationModel.load(ASSETS_DIR / 'apartment.pt',
                                  mesh_fingerprint=mesh_map.fingerprint, mesh_map=mesh_map)
    position, yaw = APARTMENT_POSE
    points = scan_at(mesh_map, position, yaw, np.random.default_rng(3))
    with_model = locate(points, mesh_map, Config(), model=model, seed=0)
    assert with_model.source == 'model' and 0.0 <= with_model.beta <= 1.0
    err_m, err_deg = _errors(with_model.best.pose, position, yaw)
    assert with_model.best.accepted and err_m < 0.05 and err_deg < 0.5
    # the MoG narrows the search: far fewer candidates than the whole floor
    assert with_model.candidates < 20_000


def test_locate_in_an_l_room_and_its_config_errors():
    mesh_map = MeshMap(l_room().vertices, l_room().faces)
    position, yaw = np.array([-3.0, 1.0, 1.2]), np.radians(-70.0)
    points = scan_at(mesh_map, position, yaw, np.random.default_rng(0))
    cfg = Config()
    cfg.floors.check_normals = False          # solid boxes: their faces point outward
    result = locate(points, mesh_map, cfg)
    err_m, err_deg = _errors(result.best.pose, position, yaw)
    assert err_m < 0.05 and err_deg < 0.5
    # evenly spaced yaws when asked for: found all the same (10 degrees apart, ICP closes it)
    cfg.heading.mode = 'uniform'
    uniform = locate(points, mesh_map, cfg)
    assert uniform.heading_source == 'uniform: heading.mode' and len(uniform.yaws) == 36
    assert _errors(uniform.best.pose, position, yaw)[0] < 0.05
    cfg.locate.grid_m = 0.0
    with pytest.raises(ConfigError, match='grid_m'):
        locate(points, mesh_map, cfg)
    with pytest.raises(NoFloorError, match='check_normals'):
        locate(points, mesh_map, Config())        # outward faces: no standable floor
    cfg.locate.grid_m = 0.25
    with pytest.raises(InputError):
        locate(np.full((100, 3), 50.0), mesh_map, cfg)      # nothing within 20 m


def test_floor_cells_are_extracted_once_per_mesh_and_settings(monkeypatch):
    """A localizer searching again (or an evaluation searching every Reinit segment) does
    not extract the floors again; other settings or another mesh do."""
    import mesh_mcl_ros.locate as loc

    calls = []
    real = loc.extract_floors
    monkeypatch.setattr(loc, 'extract_floors', lambda m, c: calls.append(1) or real(m, c))
    monkeypatch.setattr(loc, '_FLOOR_CELLS', {})
    mesh_map = MeshMap(l_room().vertices, l_room().faces)
    cfg = Config()
    cfg.floors.check_normals = False
    first = loc.floor_cells(mesh_map, cfg)
    first[:] = 0.0                                   # a copy: the cache is untouched
    again = loc.floor_cells(mesh_map, cfg)
    assert len(calls) == 1 and np.all(again == loc._floor_cells(mesh_map, cfg))
    assert len(again) > 100 and np.ptp(again[:, 0]) > 8.0    # the 10 m room, 0.25 m cells
    cfg.locate.grid_m = 0.5
    coarse = loc.floor_cells(mesh_map, cfg)
    assert len(calls) == 3 and len(coarse) < len(again) / 3   # (one call by _floor_cells)
    moved = l_room().apply_translation((20.0, 0.0, 0.0))
    loc.floor_cells(MeshMap(moved.vertices, moved.faces), cfg)
    assert len(calls) == 4


def test_seed_poses_tempers_the_scores_and_prefers_registered_hypotheses():
    class Reg:
        def __init__(self, accepted):
            self.accepted = accepted

    pose = geometry.make_pose([1.0, 2.0, 0.7], geometry.quat_from_yaw(0.3))
    other = geometry.make_pose([5.0, 2.0, 3.7], geometry.quat_from_yaw(0.3))
    far = geometry.make_pose([9.0, 2.0, 0.7], geometry.quat_from_yaw(0.3))
    hyps = [Hypothesis(pose, 93.0, Reg(True)), Hypothesis(other, 88.0, Reg(True)),
            Hypothesis(far, 120.0, Reg(False))]       # unregistered: left out
    cfg = Config()
    result = LocateResult(hyps, np.zeros(1), 'walls', 3, 'map', 1.0)
    poses, weights = seed_poses(result, cfg)
    np.testing.assert_allclose(poses, [pose, other])
    # exp(0.05 * -5) = 0.78: two storeys 5 nats apart share the particles
    assert weights == pytest.approx([1 / (1 + np.exp(-0.25)), 1 - 1 / (1 + np.exp(-0.25))])
    hyps[1] = Hypothesis(other, -7.0, Reg(True))       # 100 nats worse: 0.7 %
    poses, weights = seed_poses(LocateResult(hyps, np.zeros(1), 'walls', 3, 'map', 1.0), cfg)
    assert weights[1] == pytest.approx(np.exp(-5.0) / (1 + np.exp(-5.0)))
    # nothing registered: every hypothesis
    unreg = [Hypothesis(pose, 1.0), Hypothesis(far, 1.0)]
    poses, weights = seed_poses(LocateResult(unreg, np.zeros(1), 'walls', 2, 'map', 1.0), cfg)
    assert len(poses) == 2 and weights == pytest.approx([0.5, 0.5])
    with pytest.raises(InputError, match='no hypothesis'):
        seed_poses(LocateResult([], np.zeros(1), 'walls', 0, 'map', 1.0), cfg)


def test_a_tilted_scan_is_levelled_and_located():
    """Roll 4 degrees and pitch -5: :func:`level` recovers them from the floor and ceiling,
    and the located pose carries them (a level search ranks the right cell low in large
    rooms)."""
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
    from mesh_mcl_ros.lidar.preprocess import preprocess
    from mesh_mcl_ros.locate import level, orientations
    mesh_map = MeshMap(l_room().vertices, l_room().faces)
    cfg = Config()
    cfg.floors.check_normals = False
    yaw, roll, pitch = np.radians(25.0), np.radians(4.0), np.radians(-5.0)
    truth = geometry.make_pose([1.0, -1.5, 1.1], geometry.quat_from_yaw(
        np.array([yaw]), np.array([roll]), np.array([pitch]))[0])
    sim = LidarSimulator(mesh_map, get_pattern(cfg.sensor), cfg.noise)
    rng = np.random.default_rng(4)
    points = sim.scan_batch(truth[None], rng, cfg.preprocess)[0]
    tilt = level(preprocess(points, cfg.preprocess, np.random.default_rng(0)))
    # the world's vertical, seen in the sensor frame, is turned onto +z
    up_in_sensor = geometry.rotation(truth).inv().apply([0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(np.clip(tilt.apply(up_in_sensor)[2], -1, 1))) < 0.5
    # the candidate at the true yaw is the true orientation (Rz(yaw) after the tilt; the
    # other order is 2.8 degrees off here)
    quat = orientations(np.array([yaw]), tilt)[0]
    assert np.degrees(geometry.angle_between(quat, truth[3:])) < 1.0
    result = locate(points, mesh_map, cfg)
    err_m, err_deg = pose_error(result.best.pose, truth)
    assert result.best.accepted and err_m < 0.05 and err_deg < 0.5


def test_read_scan_formats_and_errors(tmp_path):
    import open3d as o3d
    pts = np.random.default_rng(0).uniform(-5, 5, (500, 3))
    np.save(tmp_path / 'a.npy', pts)
    assert np.allclose(read_scan(tmp_path / 'a.npy'), pts)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.vstack([pts, [[np.nan] * 3]])))
    o3d.io.write_point_cloud(str(tmp_path / 'a.pcd'), cloud)
    got = read_scan(tmp_path / 'a.pcd')
    assert got.shape == (500, 3) and np.allclose(got, pts, atol=1e-5)   # the NaN row dropped
    with pytest.raises(InputError, match='does not exist'):
        read_scan(tmp_path / 'missing.pcd')
    (tmp_path / 'a.las').write_bytes(b'x')
    with pytest.raises(InputError, match='unknown scan format'):
        read_scan(tmp_path / 'a.las')
    np.save(tmp_path / 'b.npy', np.zeros((4, 2)))
    with pytest.raises(InputError, match=r'\(N, 3\)'):
        read_scan(tmp_path / 'b.npy')


def test_mesh_from_scan_of_a_box_room_lies_on_its_walls():
    """A dense scan from inside a 6 x 4 x 3 m box: the Poisson mesh's vertices lie on the
    box's faces (median distance below 1 cm)."""
    box = trimesh.creation.box(extents=(6.0, 4.0, 3.0))
    box_map = MeshMap(box.vertices, box.faces)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(60_000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t = box_map.cast(np.zeros_like(dirs), dirs)
    points = dirs[np.isfinite(t)] * t[np.isfinite(t), None]
    mesh = mesh_from_scan(points, depth=8)
    d = np.abs(np.abs(mesh.vertices) - np.array([3.0, 2.0, 1.5])).min(axis=1)
    assert np.median(d) < 0.01
    assert np.percentile(d, 95) < 0.05
    with pytest.raises(InputError, match='at least 100'):
        mesh_from_scan(points[:10])


def test_locate_and_reconstruct_commands(tmp_path, capsys):
    mesh = l_room()
    mesh_path = tmp_path / 'room.ply'
    mesh.export(mesh_path)
    mesh_map = MeshMap(mesh.vertices, mesh.faces)
    position, yaw = np.array([2.0, -1.5, 1.0]), np.radians(120.0)
    np.save(tmp_path / 'scan.npy', scan_at(mesh_map, position, yaw, np.random.default_rng(1)))
    assert main(['locate', '--mesh', str(mesh_path), '--scan', str(tmp_path / 'scan.npy'),
                 '--out', str(tmp_path / 'out'), '--json', '--no-progress',
                 '--set', 'floors.check_normals=false']) == 0
    report = json.loads(capsys.readouterr().out)
    best = report['hypotheses'][0]
    assert best['registered']
    assert np.hypot(best['x'] - 2.0, best['y'] + 1.5) < 0.05
    assert abs((best['yaw_deg'] - 120.0 + 180) % 360 - 180) < 0.5
    assert (tmp_path / 'out' / 'locate.png').stat().st_size > 10_000
    assert json.loads((tmp_path / 'out' / 'locate.json').read_text())['source'] == 'map'
    assert main(['reconstruct', str(tmp_path / 'scan.npy'), '--out',
                 str(tmp_path / 'rec.ply'), '--depth', '7', '--json']) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec['faces'] > 1000 and (tmp_path / 'rec.ply').is_file()


def test_real_room_scan_is_located_in_the_mesh_of_the_other_scan(shared_data):
    """Real data, no model, no initial pose: the PCL room scans (two positions in one
    furnished room, ~112k points each). A mesh is reconstructed from scan 1; scan 2 is
    located in it and compared with the ICP reference of the two point clouds."""
    folder = shared_data / 'scans' / 'pcl_room_scans'
    scan1, scan2 = read_scan(folder / 'room_scan1.pcd'), read_scan(folder / 'room_scan2.pcd')
    ref = pcl_reference_pose(scan1, scan2)
    mesh = mesh_from_scan(scan1)
    mesh_map = MeshMap(mesh.vertices, mesh.faces)
    result = locate(scan2, mesh_map, Config(), seed=0)
    # the heading search reads the real walls: a Manhattan room gives 4 candidates, one
    # within 1 degree of the truth
    assert result.heading_source == 'walls' and len(result.yaws) == 4
    ref_yaw = float(geometry.yaw_of(ref[3:]))
    gaps = np.abs(np.angle(np.exp(1j * (result.yaws - ref_yaw))))
    assert np.degrees(gaps.min()) < 1.0
    err = np.linalg.norm(result.best.pose[:3] - ref[:3])
    err_deg = np.degrees(geometry.angle_between(result.best.pose[3:], ref[3:]))
    assert result.best.accepted and err < 0.05 and err_deg < 0.5
    # and it is not a near tie: the second hypothesis scores clearly lower
    assert result.best.score - result.hypotheses[1].score > 60.0 and not result.ambiguous


def test_identical_storeys_are_reported_as_ambiguous():
    """Two storeys that look the same to the LiDAR: both are among the hypotheses, at the
    same x, y, and the answer says it is ambiguous instead of picking one with confidence."""
    from meshes import PITCH, solid
    parts = [solid([-5.2, -3.2, lv * PITCH - 0.25], [5.2, 3.2, lv * PITCH]) for lv in range(3)]
    for lv in range(2):
        z0, z1 = lv * PITCH, lv * PITCH + PITCH - 0.25
        parts += [solid([-5.2, -3.2, z0], [-5.0, 3.2, z1]), solid([5.0, -3.2, z0], [5.2, 3.2, z1]),
                  solid([-5.0, -3.2, z0], [5.0, -3.0, z1]), solid([-5.0, 3.0, z0], [5.0, 3.2, z1]),
                  solid([-2.3, -1.3, z0], [-1.7, -0.7, z1])]      # the same pillar on both
    mesh = trimesh.util.concatenate(parts)
    mesh_map = MeshMap(mesh.vertices, mesh.faces)
    position, yaw = np.array([1.5, 0.5, 0.8]), np.radians(15.0)
    points = scan_at(mesh_map, position, yaw, np.random.default_rng(2))
    result = locate(points, mesh_map, Config())
    assert result.ambiguous
    top2 = np.stack([h.pose[:3] for h in result.hypotheses[:2]])
    assert np.allclose(top2[:, :2], position[:2], atol=0.05)
    assert sorted(np.round(top2[:, 2] - position[2], 1)) == [0.0, PITCH]


def test_a_mesh_whose_walls_face_every_way_is_searched_uniformly_and_says_so():
    """A round room (360 wall facets: a flat wall histogram): the heading search has no
    direction to go by and falls back to evenly spaced yaws, and the search reports that,
    not 'walls'."""
    from mesh_mcl_ros.config import Config
    from mesh_mcl_ros.locate import search_yaws
    from mesh_mcl_ros.mesh import MeshMap

    drum = trimesh.creation.cylinder(radius=6.0, height=3.0, sections=360)
    drum.apply_translation((0, 0, 1.5))
    cfg = Config()
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2048, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    yaws, source = search_yaws((d * 3.0).astype(np.float32), MeshMap.from_trimesh(drum), cfg)
    assert source == 'uniform: no walls in the mesh'
    assert len(yaws) == cfg.locate.uniform_yaws
