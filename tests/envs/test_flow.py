import numpy as np

from densephys.envs.flow import ground_truth_flow, pose_to_matrix, project_gl, quat_to_matrix


def _plane(h=8, w=8, z=0.5, f=10.0):
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    x = (u - K[0, 2]) / f * z
    y = (v - K[1, 2]) / f * z
    pos_gl = np.stack([x, -y, -np.full_like(x, z)], -1)  # OpenGL frame: y up, z backwards
    return K, pos_gl


def test_projection_recovers_pixel_centres():
    K, pos = _plane()
    uv = project_gl(pos, K)
    u, v = np.meshgrid(np.arange(8) + 0.5, np.arange(8) + 0.5)
    np.testing.assert_allclose(uv[..., 0], u, atol=1e-9)
    np.testing.assert_allclose(uv[..., 1], v, atol=1e-9)


def test_translation_flow_is_f_dx_over_z():
    K, pos = _plane(z=0.5, f=10.0)
    seg = np.zeros((8, 8), np.uint8)
    seg[2:5, 2:5] = 1
    cam2world = np.eye(4)  # camera frame == world frame
    before = np.array([[0, 0, 0, 1, 0, 0, 0.0]])
    after = np.array([[0.05, -0.02, 0, 1, 0, 0, 0.0]])  # move +x, -y (world == GL camera frame)
    flow = ground_truth_flow(pos, seg, cam2world, K, before, after)
    np.testing.assert_allclose(flow[0][seg == 1], 10 * 0.05 / 0.5, atol=1e-6)  # columns: +x
    np.testing.assert_allclose(flow[1][seg == 1], 10 * 0.02 / 0.5, atol=1e-6)  # rows grow downwards = -y
    assert np.all(flow[:, seg == 0] == 0)


def test_rotation_about_object_centre():
    # rotating 90 deg about the optical axis through the image centre maps (du, dv) = rot(p) - p
    K, pos = _plane(z=1.0, f=8.0)
    seg = np.ones((8, 8), np.uint8)
    q = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]  # +90 deg about z (the GL camera's z axis)
    flow = ground_truth_flow(pos, seg, np.eye(4), K, np.array([[0, 0, 0, 1, 0, 0, 0.0]]), np.array([[0, 0, 0, *q]]))
    uv = project_gl(pos, K)
    c = np.array([4.0, 4.0])
    rel = uv - c
    expected = np.stack([rel[..., 1], -rel[..., 0]], -1) + c - uv  # image y points down
    np.testing.assert_allclose(np.moveaxis(flow, 0, -1), expected, atol=1e-6)


def test_quaternion_matrix_round_trip():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 4))
    R = quat_to_matrix(q)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    T = pose_to_matrix(np.c_[rng.normal(size=(5, 3)), q])
    assert T.shape == (5, 4, 4) and np.allclose(T[:, 3], [0, 0, 0, 1])
