import numpy as np

from mesh_mcl_ros import geometry as g


def test_compose_inverse_identity(rng):
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    poses = g.make_pose(rng.normal(size=(5, 3)), q)
    ident = g.compose(poses, g.inverse(poses))
    np.testing.assert_allclose(ident[:, :3], 0, atol=1e-12)
    np.testing.assert_allclose(np.abs(ident[:, 6]), 1, atol=1e-12)


def test_relative_then_compose(rng):
    a = g.make_pose([1, 2, 3], g.quat_from_yaw(0.3))
    b = g.make_pose([4, -1, 3.5], g.quat_from_yaw(-1.2))
    d = g.relative(a, b)
    np.testing.assert_allclose(g.compose(a, d), b, atol=1e-12)


def test_yaw_roundtrip():
    yaws = np.linspace(-3.0, 3.0, 7)
    np.testing.assert_allclose(g.yaw_of(g.quat_from_yaw(yaws)), yaws, atol=1e-12)


def test_transform_points_rotation():
    pose = g.make_pose([1, 0, 0], g.quat_from_yaw(np.pi / 2))
    out = g.transform_points(pose, np.array([[1.0, 0, 0]]))
    np.testing.assert_allclose(out, [[1, 1, 0]], atol=1e-12)


def test_circular_mean_wraps():
    assert abs(abs(g.circular_mean(np.array([3.1, -3.1]))) - np.pi) < 0.05
