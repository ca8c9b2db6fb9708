"""PointCloud2 <-> numpy for every layout, and refusal of malformed messages."""

from __future__ import annotations

import array

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField

from mesh_mcl_ros.ros import pointcloud2 as pc2
from mesh_mcl_ros.ros.conversions import stamp_ns


def _points(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(-30.0, 30.0, size=(n, 3))


def test_xt32_round_trip_keeps_every_field(rng):
    pts = _points(rng, 500).astype(np.float32)
    times = 1700000000.0 + np.linspace(0.0, 0.1, 500)
    rings = rng.integers(0, 32, 500)
    msg = pc2.to_msg(pc2.pack_xt32(pts, times, rings), 1_700_000_000_123_456_789, 'lidar')
    assert msg.point_step == 48 and msg.row_step == 48 * 500 and len(msg.data) == 48 * 500
    assert stamp_ns(msg.header.stamp) == 1_700_000_000_123_456_789
    assert [f.name for f in msg.fields] == ['x', 'y', 'z', 'intensity', 'timestamp', 'ring']
    np.testing.assert_array_equal(pc2.read_xyz(msg), pts)
    rec = pc2.read_points(msg)
    np.testing.assert_array_equal(rec['timestamp'], times)
    np.testing.assert_array_equal(rec['ring'], rings)
    assert rec['ring'].dtype == np.uint16 and rec['timestamp'].dtype == np.float64


LAYOUTS = {
    'packed_f32': dict(dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4')]),
    'float64': dict(dtype=[('x', '<f8'), ('y', '<f8'), ('z', '<f8')]),
    'padded_step': dict(dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4')], point_step=32),
    'shuffled_offsets': dict(dtype={'names': ['z', 'i', 'x', 'y'],
                                    'formats': ['<f4', '<u2', '<f8', '<f4'],
                                    'offsets': [0, 4, 8, 16], 'itemsize': 24}),
    'organised': dict(dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('t', '<f8')],
                      height=8),
    'big_endian_f32': dict(dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4')], bigendian=True),
    'big_endian_f64_organised': dict(dtype=[('x', '<f8'), ('y', '<f8'), ('z', '<f8'),
                                            ('r', '<u2')], bigendian=True, height=4),
    'row_padding': dict(dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4')], height=4,
                        row_padding=12),
    'mixed_types': dict(dtype=[('x', '<f8'), ('y', '<f4'), ('z', '<f8'), ('c', '<i1'),
                               ('v', '<i4', (3,))]),
}


@pytest.mark.parametrize('name', sorted(LAYOUTS))
def test_layout_round_trip(name, rng):
    spec = dict(LAYOUTS[name])
    n = 64
    rec = np.zeros(n, dtype=np.dtype(spec.pop('dtype')))
    xyz = _points(rng, n)
    xyz[3] = np.nan            # non-finite points are removed, nothing else
    xyz[10, 1] = np.inf
    for i, axis in enumerate('xyz'):
        rec[axis] = xyz[:, i]
    msg = pc2.to_msg(pc2.pack_structured(rec, **spec), 5, 'lidar')
    assert bool(msg.is_bigendian) == spec.get('bigendian', False)
    assert msg.height == spec.get('height', 1)
    got = pc2.read_xyz(msg)
    keep = np.isfinite(xyz).all(axis=1)
    want = np.stack([rec[a] for a in 'xyz'], axis=1).astype(np.float32)[keep]
    assert got.dtype == np.float32 and got.shape == (keep.sum(), 3)
    np.testing.assert_array_equal(got, want)
    # every field survives the trip
    back = pc2.read_points(msg)
    for fname in rec.dtype.names:
        np.testing.assert_array_equal(back[fname], rec[fname])


def test_float64_beyond_float32_range_is_dropped():
    rec = np.zeros(3, dtype=[('x', '<f8'), ('y', '<f8'), ('z', '<f8')])
    rec['x'] = [1.0, 1e300, 2.0]
    got = pc2.read_xyz(pc2.to_msg(pc2.pack_structured(rec), 0, 'lidar'))
    np.testing.assert_array_equal(got[:, 0], [1.0, 2.0])


def _base_msg(n: int = 10) -> PointCloud2:
    rec = np.zeros(n, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4')])
    rec['x'] = np.arange(n)
    return pc2.to_msg(pc2.pack_structured(rec), 0, 'lidar')


def _mutate(kind: str) -> PointCloud2:
    msg = _base_msg()
    if kind == 'short_data':
        msg.data = array.array('B', bytes(msg.data)[:-5])
    elif kind == 'missing_z':
        msg.fields = [f for f in msg.fields if f.name != 'z']
    elif kind == 'empty':
        msg.width = 0
    elif kind == 'huge_dims':
        msg.width, msg.height = 2 ** 32 - 1, 2 ** 20
    elif kind == 'row_step_small':       # an organised cloud: a real inconsistency
        rec = np.zeros(10, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4')])
        msg = pc2.to_msg(pc2.pack_structured(rec, height=2), 0, 'lidar')
        msg.row_step = 5
    elif kind == 'duplicate_names':
        msg.fields[1].name = 'x'
    elif kind == 'zero_step':
        msg.point_step = 0
    elif kind == 'field_outside_step':
        msg.fields[2].offset = 10
    elif kind == 'bad_datatype':
        msg.fields[0].datatype = 42
    elif kind == 'int_xyz':
        msg.fields[0].datatype = PointField.INT32
    elif kind == 'all_nan':
        msg.data = array.array('B', np.full(30, np.nan, '<f4').tobytes())
    elif kind == 'count_zero':
        msg.fields[1].count = 0
    return msg


@pytest.mark.parametrize('kind', ['short_data', 'missing_z', 'empty', 'huge_dims',
                                  'row_step_small', 'zero_step', 'field_outside_step',
                                  'bad_datatype', 'int_xyz', 'all_nan', 'count_zero',
                                  'duplicate_names'])
def test_malformed_clouds_raise_pointcloud_error(kind):
    with pytest.raises(pc2.PointCloudError):
        pc2.read_xyz(_mutate(kind))


def test_reads_rosbags_style_objects():
    """Duck typing: numpy data and plain attribute objects (what rosbags deserializes)."""
    class F:
        def __init__(self, name, offset):
            self.name, self.offset, self.datatype, self.count = name, offset, 7, 1

    class M:
        height, width, point_step, row_step, is_bigendian = 1, 2, 12, 24, False
        fields = [F('x', 0), F('y', 4), F('z', 8)]
        data = np.array([1, 2, 3, 4, 5, 6], '<f4').view(np.uint8)

    np.testing.assert_array_equal(pc2.read_xyz(M()), [[1, 2, 3], [4, 5, 6]])


@pytest.mark.parametrize('field, dtype, scale, absolute', [
    ('timestamp', '<f8', 1.0, True),      # PandarXT: absolute seconds
    ('timestamp', '<f8', 1e-9, True),     # Livox: absolute nanoseconds
    ('timestamp', '<f8', 1.0, False),     # a driver writing offsets into `timestamp`
    ('time', '<f4', 1.0, False),          # Velodyne: seconds after the header stamp
    ('t', '<u4', 1e-9, False),            # Ouster: nanoseconds after the header stamp
    ('offset_time', '<u4', 1e-9, False),  # Livox CustomMsg as PointCloud2: ns after stamp
])
def test_point_times_of_common_drivers(field, dtype, scale, absolute, rng):
    n, stamp = 40, 1_700_000_000_500_000_000
    rel = np.linspace(0.0, 0.099, n)
    rec = np.zeros(n, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), (field, dtype)])
    xyz = _points(rng, n)
    xyz[5] = np.nan
    for i, axis in enumerate('xyz'):
        rec[axis] = xyz[:, i]
    rec[field] = ((stamp / 1e9 + rel) if absolute else rel) / scale
    msg = pc2.to_msg(pc2.pack_structured(rec), stamp, 'lidar')
    pts, times = pc2.read_xyz_time(msg)
    assert len(pts) == len(times) == n - 1
    np.testing.assert_allclose(times - stamp / 1e9, np.delete(rel, 5), atol=2e-6)
    # no time field: None
    plain = pc2.to_msg(pc2.pack_structured(rec[['x', 'y', 'z']].copy()), stamp, 'lidar')
    assert pc2.read_xyz_time(plain)[1] is None


def test_point_times_on_another_clock_are_not_trusted(rng):
    """A LiDAR whose clock is 3 s off the host's: de-skewing with those times would move
    every point by 3 s of motion; the times are dropped and the points kept."""
    n, stamp = 40, 1_700_000_000_500_000_000
    rec = np.zeros(n, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('timestamp', '<f8')])
    rec['x'] = _points(rng, n)[:, 0]
    rec['timestamp'] = stamp / 1e9 + 3.0 + np.linspace(0.0, 0.099, n)
    pts, times = pc2.read_xyz_time(pc2.to_msg(pc2.pack_structured(rec), stamp, 'lidar'))
    assert len(pts) == n and times is None


@pytest.mark.parametrize('row_step', [0, 12])
def test_single_row_cloud_with_a_stale_row_step_is_read(row_step):
    msg = _base_msg()                       # 10 points, point_step 12: row_step should be 120
    msg.row_step = row_step
    np.testing.assert_array_equal(pc2.read_xyz(msg)[:, 0], np.arange(10))


def test_unnamed_field_is_a_pointcloud_error():
    msg = _base_msg()
    msg.fields.append(PointField(name='', offset=0, datatype=PointField.FLOAT32, count=1))
    with pytest.raises(pc2.PointCloudError, match='without a name'):
        pc2.read_points(msg)
    assert len(pc2.read_xyz(msg)) == 10      # x, y, z are still readable


def test_writer_is_dense_only_without_nan():
    rec = np.zeros(4, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4')])
    assert pc2.pack_structured(rec).is_dense
    rec['y'][2] = np.nan
    assert not pc2.pack_structured(rec).is_dense
