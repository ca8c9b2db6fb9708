"""mesh.loading and mesh.scene: formats, clear errors, IFC, the ray-casting map."""

import hashlib
import pickle
import time
import zipfile

import numpy as np
import pytest
import trimesh

from mesh_mcl_ros.config import MeshConfig
from mesh_mcl_ros.errors import ConfigError, MeshLoadError
from mesh_mcl_ros.mesh import load_mesh, MeshMap
from mesh_mcl_ros.mesh.ifc import _unzip_ifc
from mesh_mcl_ros.mesh.loading import save_mesh, Y_UP_TO_Z_UP

FZK = 'buildings/kit_fzk_haus/AC20-FZK-Haus.ifc'


def box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo).apply_translation((lo + hi) / 2)


@pytest.mark.parametrize('ext', ['ply', 'obj', 'stl', 'off', 'glb'])
def test_formats_round_trip(tmp_path, ext):
    mesh = box((1, 2, 0), (5, 4, 3))
    path = save_mesh(mesh, tmp_path / f'b.{ext}')
    loaded = load_mesh(path)
    np.testing.assert_allclose(loaded.bounds, [[1, 2, 0], [5, 4, 3]], atol=1e-5)
    assert len(loaded.faces) == 12


def test_gltf_is_read_y_up_and_other_axes_on_request(tmp_path):
    """A GLB as Blender writes it (y up, glTF 2.0) stands upright; mesh.up_axis overrides."""
    mesh = box((1, 2, 0), (5, 4, 3))                          # z up: 3 m high
    y_up = mesh.copy().apply_transform(np.linalg.inv(Y_UP_TO_Z_UP))
    np.testing.assert_allclose(y_up.bounds, [[1, 0, -4], [5, 3, -2]], atol=1e-9)
    y_up.export(tmp_path / 'blender.glb')
    y_up.export(tmp_path / 'y_up.obj')
    z_up = [[1, 2, 0], [5, 4, 3]]
    np.testing.assert_allclose(load_mesh(tmp_path / 'blender.glb').bounds, z_up, atol=1e-5)
    np.testing.assert_allclose(load_mesh(tmp_path / 'y_up.obj', MeshConfig(up_axis='y')).bounds,
                               z_up, atol=1e-5)
    np.testing.assert_allclose(load_mesh(tmp_path / 'blender.glb', MeshConfig(up_axis='z'))
                               .bounds, y_up.bounds, atol=1e-5)
    with pytest.raises(ConfigError, match='up_axis'):
        load_mesh(tmp_path / 'y_up.obj', MeshConfig(up_axis='x'))


def test_scale_takes_a_mesh_in_other_units_to_metres(tmp_path):
    feet = box((0, 0, 0), (40, 30, 9.0))                      # 12.2 m x 9.1 m x 2.74 m
    feet.export(tmp_path / 'ft.ply')
    loaded = load_mesh(tmp_path / 'ft.ply', MeshConfig(scale=0.3048))
    np.testing.assert_allclose(loaded.bounds[1], [12.192, 9.144, 2.7432], atol=1e-6)
    for bad in (0.0, -1.0, float('nan')):
        with pytest.raises(ConfigError, match='mesh.scale'):
            load_mesh(tmp_path / 'ft.ply', MeshConfig(scale=bad))


def test_glb_scene_is_concatenated(tmp_path):
    scene = trimesh.Scene([box((0, 0, 0), (1, 1, 1)), box((4, 0, 0), (5, 1, 3))])
    scene.apply_transform(np.linalg.inv(Y_UP_TO_Z_UP))         # written y up, as glTF says
    path = tmp_path / 's.glb'
    scene.export(path)
    loaded = load_mesh(path)
    assert len(loaded.faces) == 24
    np.testing.assert_allclose(loaded.bounds, [[0, 0, 0], [5, 1, 3]], atol=1e-5)


def test_missing_file(tmp_path):
    with pytest.raises(MeshLoadError, match='does not exist'):
        load_mesh(tmp_path / 'nope.ply')


def test_text_file_named_ply(tmp_path):
    path = tmp_path / 'notes.ply'
    path.write_text('this is not a mesh\njust text\n')
    with pytest.raises(MeshLoadError, match='notes.ply'):
        load_mesh(path)


def test_unsupported_extension(tmp_path):
    path = tmp_path / 'cloud.xyz'
    path.write_text('0 0 0\n')
    with pytest.raises(MeshLoadError, match='unsupported mesh format'):
        load_mesh(path)


def test_empty_mesh(tmp_path):
    path = tmp_path / 'empty.ply'
    path.write_text('ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n'
                    'property float y\nproperty float z\nelement face 0\n'
                    'property list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n')
    with pytest.raises(MeshLoadError, match='no triangles'):
        load_mesh(path)
    with pytest.raises(MeshLoadError, match='no triangles'):
        MeshMap.from_trimesh(trimesh.Trimesh())


def test_millimetre_mesh(tmp_path):
    mm = box((0, 0, 0), (12000, 8000, 2700))  # a room in millimetres
    with pytest.raises(MeshLoadError, match='mesh.scale=0.001'):
        MeshMap.from_trimesh(mm)
    path = tmp_path / 'mm.stl'
    mm.export(path)
    with pytest.raises(MeshLoadError, match='millimetres'):
        load_mesh(path)
    np.testing.assert_allclose(load_mesh(path, MeshConfig(scale=0.001)).bounds[1],
                               [12, 8, 2.7], atol=1e-9)
    tall = box((0, 0, 0), (900, 900, 2700))  # storey-height units, small footprint
    with pytest.raises(MeshLoadError, match='millimetres'):
        MeshMap.from_trimesh(tall)


def test_fingerprint_and_bounds():
    mesh = box((0, 0, 0), (2, 3, 4))
    a, b = MeshMap.from_trimesh(mesh), MeshMap.from_trimesh(mesh.copy())
    expected = hashlib.sha256(np.asarray(mesh.vertices, np.float64).tobytes()
                              + np.asarray(mesh.faces, np.int64).tobytes()).hexdigest()
    assert a.legacy_fingerprint == b.legacy_fingerprint == expected
    assert a.fingerprint == b.fingerprint and a.matches(expected) and a.matches(a.fingerprint)
    moved = mesh.copy()
    moved.vertices[0, 0] += 1e-6
    assert MeshMap.from_trimesh(moved).fingerprint != a.fingerprint
    np.testing.assert_allclose(a.bounds, [[0, 0, 0], [2, 3, 4]])
    back = a.to_trimesh()
    np.testing.assert_array_equal(back.faces, mesh.faces)


def test_fingerprint_ignores_vertex_face_and_corner_order_but_not_winding():
    """Issue 10: the same surfaces in another order (an IFC's elements, a re-exported PLY)
    are the same map; a flipped face is not (normals are part of it)."""
    from mesh_mcl_ros.mesh.scene import mesh_fingerprint

    mesh = box((0, 0, 0), (2, 3, 4))
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    reference = mesh_fingerprint(v, f)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(v))               # vertices renumbered
    f2 = np.argsort(perm)[f][rng.permutation(len(f))]   # faces shuffled
    f2 = np.roll(f2, 1, axis=1)                  # each face starts at another corner
    assert mesh_fingerprint(v[perm], f2) == reference
    unwelded = v[f].reshape(-1, 3)               # every face with its own three vertices
    assert mesh_fingerprint(unwelded, np.arange(len(unwelded)).reshape(-1, 3)) == reference
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    assert mesh_fingerprint(v, flipped) != reference
    assert MeshMap(v[perm], f2).fingerprint == MeshMap(v, f).fingerprint
    assert MeshMap(v[perm], f2).legacy_fingerprint != MeshMap(v, f).legacy_fingerprint


def test_cast_distances_and_misses():
    m = MeshMap.from_trimesh(box((0, 0, 0), (10, 8, 3)))
    origins = np.array([[3.0, 2.0, 1.0]] * 5)
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]], float)
    np.testing.assert_allclose(m.cast(origins, dirs), [7, 3, 6, 2, 1], atol=1e-5)
    outside = m.cast(np.array([[20.0, 0, 0]]), np.array([[1.0, 0, 0]]))
    assert np.isinf(outside).all()


def test_meshmap_pickles_for_worker_processes():
    m = MeshMap.from_trimesh(box((0, 0, 0), (10, 8, 3)))
    back = pickle.loads(pickle.dumps(m))
    assert back.fingerprint == m.fingerprint
    np.testing.assert_allclose(back.cast(np.array([[3.0, 2.0, 1.0]]), np.array([[1.0, 0, 0]])),
                               [7.0], atol=1e-5)


def test_cast_keeps_precision_far_from_origin():
    """Georeferenced coordinates (10^6 m) would lose centimetres in plain float32."""
    shift = np.array([2_600_123.4, 1_200_456.7, 431.2])
    m = MeshMap.from_trimesh(box((0, 0, 0), (10, 8, 3)).apply_translation(shift))
    d = m.cast(np.array([[3.0, 2.0, 1.0]]) + shift, np.array([[1.0, 0.0, 0.0]]))
    assert abs(d[0] - 7.0) < 1e-3


def test_ifczip_unzips(shared_data, tmp_path):
    src = shared_data / FZK
    archive = tmp_path / 'haus.ifczip'
    with zipfile.ZipFile(archive, 'w') as zf:
        zf.write(src, 'inner/AC20-FZK-Haus.ifc')
    out = _unzip_ifc(archive, tmp_path)
    assert out.read_bytes() == src.read_bytes()
    bad = tmp_path / 'bad.ifczip'
    bad.write_text('not a zip')
    with pytest.raises(MeshLoadError, match='ifczip'):
        load_mesh(bad)


def test_ifc_fzk_haus(shared_data):
    from mesh_mcl_ros.config import Config
    from mesh_mcl_ros.mesh import Building
    t0 = time.perf_counter()
    mesh = load_mesh(shared_data / FZK)
    print(f'FZK-Haus IFC load: {time.perf_counter() - t0:.1f} s, {len(mesh.faces)} faces')
    assert 15_000 < len(mesh.faces) < 30_000
    ext = mesh.extents
    assert 12 < ext[0] < 20 and 10 < ext[1] < 18 and 6 < ext[2] < 9  # house + site, metres
    b = Building.from_mesh(mesh, Config())
    heights = b.floor_heights()
    assert len(heights) == 2
    np.testing.assert_allclose(heights, [0.0, 2.7], atol=0.05)
    assert 300 < b.volume_m3 < 1000  # 2 storeys of about 12 m x 10 m
    with pytest.raises(ConfigError, match='IFC file is converted'):
        load_mesh(shared_data / FZK, MeshConfig(scale=0.001))


def test_ifc_class_names_are_checked_against_every_schema():
    ifcopenshell = pytest.importorskip('ifcopenshell')
    from mesh_mcl_ros.mesh.ifc import is_ifc_class
    assert is_ifc_class('IfcFurniture', ifcopenshell)         # IFC4 only: still a class
    assert is_ifc_class('IfcFurnishingElement', ifcopenshell)
    assert not is_ifc_class('IfcFurnitur', ifcopenshell)      # a typo in mesh.ifc_exclude


INSTITUTE = 'buildings/kit_institute/AC20-Institute-Var-2.ifczip'
_FINGERPRINT_SCRIPT = ('import sys; from mesh_mcl_ros.mesh import load_mesh, MeshMap; '
                       'print(MeshMap.from_trimesh(load_mesh(sys.argv[1])).fingerprint)')


@pytest.mark.parametrize('name,loads', [(FZK, 3), (INSTITUTE, 3)])
def test_ifc_loads_are_identical_across_processes(shared_data, name, loads):
    """Issue 10: the geometry iterator's element order changes between runs; the mesh (and
    so the fingerprint a trained model is checked against) must not."""
    import subprocess
    import sys

    prints = {subprocess.run([sys.executable, '-c', _FINGERPRINT_SCRIPT, str(shared_data / name)],
                             capture_output=True, text=True, check=True).stdout.strip()
              for _ in range(loads)}
    assert len(prints) == 1 and len(next(iter(prints))) == 64, prints


def test_a_y_up_mesh_read_z_up_is_warned_about(tmp_path, caplog):
    """Blender's OBJ export is y up: read z up (``mesh.up_axis: auto`` for OBJ) its floors
    face +-y; the loader says so and how to load it, and a z-up building is not warned."""
    from mesh_mcl_ros.worlds import load_building_mesh

    building = load_building_mesh('apartment')
    building.export(tmp_path / 'z_up.obj')
    sideways = building.copy()
    sideways.apply_transform(np.linalg.inv(Y_UP_TO_Z_UP))
    sideways.export(tmp_path / 'y_up.obj')
    caplog.set_level('WARNING')
    load_mesh(tmp_path / 'z_up.obj', MeshConfig())
    assert 'looks y up' not in caplog.text
    load_mesh(tmp_path / 'y_up.obj', MeshConfig())
    assert 'looks y up' in caplog.text and 'mesh.up_axis=y' in caplog.text
    caplog.clear()
    fixed = load_mesh(tmp_path / 'y_up.obj', MeshConfig(up_axis='y'))
    assert 'looks y up' not in caplog.text
    np.testing.assert_allclose(fixed.bounds, building.bounds, atol=1e-4)


def test_a_centimetre_mesh_is_told_both_scales(tmp_path):
    cm = box((0, 0, 0), (2500, 1200, 270))        # a 25 m building in centimetres
    cm.export(tmp_path / 'cm.ply')
    with pytest.raises(MeshLoadError, match=r'mesh.scale=0.01 \[25.0, 12.0, 2.7\] m'):
        load_mesh(tmp_path / 'cm.ply', MeshConfig())
