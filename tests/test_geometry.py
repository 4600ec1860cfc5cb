import numpy as np
import pytest

from eliot_lo.core import geometry as g


def random_se3(rng, n):
    rotvec = rng.normal(size=(n, 3)) * rng.uniform(0, np.pi, size=(n, 1)) / np.sqrt(3)
    return g.make_se3(g.axis_angle_to_matrix(rotvec), rng.normal(scale=5.0, size=(n, 3)))


def test_inverse_of_compose(rng):
    A, B = random_se3(rng, 50), random_se3(rng, 50)
    lhs = g.inverse(g.compose(A, B))
    rhs = g.compose(g.inverse(B), g.inverse(A))
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)
    np.testing.assert_allclose(g.compose(A, g.inverse(A)), np.broadcast_to(np.eye(4), A.shape), atol=1e-12)
    assert g.is_se3(A)


def test_relative_and_accumulate_round_trip(rng):
    poses = g.accumulate(random_se3(rng, 20))
    np.testing.assert_allclose(poses[0], np.eye(4))
    rel = g.relative_motions(poses)
    np.testing.assert_allclose(g.accumulate(rel), poses, atol=1e-9)
    np.testing.assert_allclose(poses[3] @ rel[3], poses[4], atol=1e-9)


def test_quaternion_round_trip_all_angles(rng):
    R = g.axis_angle_to_matrix(np.zeros(3))
    np.testing.assert_allclose(R, np.eye(3))
    rotvec = rng.normal(size=(500, 3))
    rotvec /= np.linalg.norm(rotvec, axis=1, keepdims=True)
    rotvec *= rng.uniform(0, np.pi, size=(500, 1))
    rotvec[:5] = [[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [0, 0, 0], [1e-9, 0, 0]]
    R = g.axis_angle_to_matrix(rotvec)
    q = g.matrix_to_quat(R)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(g.quat_to_matrix(q), R, atol=1e-9)
    np.testing.assert_allclose(g.quat_to_matrix(-q), R, atol=1e-9)
    np.testing.assert_allclose(g.axis_angle_to_matrix(g.matrix_to_axis_angle(R)), R, atol=1e-9)
    np.testing.assert_allclose(g.rotation_angle(R), np.linalg.norm(rotvec, axis=1), atol=1e-6)


def test_quat_multiply_matches_matrix_product(rng):
    A, B = random_se3(rng, 30)[:, :3, :3], random_se3(rng, 30)[:, :3, :3]
    qa, qb = g.matrix_to_quat(A), g.matrix_to_quat(B)
    np.testing.assert_allclose(g.quat_to_matrix(g.quat_multiply(qa, qb)), A @ B, atol=1e-9)


def test_rot_axes_right_handed():
    np.testing.assert_allclose(g.rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(g.rot_x(np.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(g.rot_y(np.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-12)


def test_dual_quaternion_round_trip_and_sign(rng):
    T = random_se3(rng, 200)
    dq = g.matrix_to_dual_quat(T)
    assert dq.shape == (200, 8)
    assert np.all(dq[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(dq[:, :4], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(dq[:, :4] * dq[:, 4:], axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(g.dual_quat_to_matrix(dq), T, atol=1e-9)
    # q and -q are the same motion
    np.testing.assert_allclose(g.dual_quat_to_matrix(-dq), T, atol=1e-9)
    np.testing.assert_allclose(g.dual_quat_canonical(-dq), dq, atol=1e-15)
    np.testing.assert_allclose(g.dual_quat_translation(dq), T[:, :3, 3], atol=1e-9)


def test_dual_quaternion_compose_and_inverse(rng):
    A, B = random_se3(rng, 40), random_se3(rng, 40)
    prod = g.dual_quat_multiply(g.matrix_to_dual_quat(A), g.matrix_to_dual_quat(B))
    np.testing.assert_allclose(g.dual_quat_to_matrix(prod), A @ B, atol=1e-9)
    inv = g.dual_quat_conjugate(g.matrix_to_dual_quat(A))
    np.testing.assert_allclose(g.dual_quat_to_matrix(inv), g.inverse(A), atol=1e-9)


def test_dual_quat_normalize_projects(rng):
    dq = g.matrix_to_dual_quat(random_se3(rng, 10))
    noisy = 3.0 * dq + rng.normal(scale=1e-3, size=dq.shape)
    n = g.dual_quat_normalize(noisy)
    np.testing.assert_allclose(np.linalg.norm(n[:, :4], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(n[:, :4] * n[:, 4:], axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(n, dq, atol=1e-2)


def test_dual_quat_normalize_degenerate_real_part_is_identity(rng):
    """|qr| below eps (1e-6): identity, not qd / |qr| (~1e12) and not NaN; above: normalised."""
    dq = np.zeros((4, 8))
    dq[:, 4:] = rng.normal(size=(4, 4))
    dq[1, :4] = [1e-9, -1e-9, 0.0, 1e-9]
    dq[2, :4] = [0.0, 0.0, -3e-7, 0.0]
    dq[3, :4] = [0.0, 2e-6, 0.0, 0.0]  # just above the guard: a proper 180 degree turn
    with np.errstate(all="raise"):
        n = g.dual_quat_normalize(dq)
    np.testing.assert_array_equal(n[:3], np.tile([1.0, 0, 0, 0, 0, 0, 0, 0], (3, 1)))
    np.testing.assert_allclose(n[3, :4], [0.0, 1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(n[3, :4] @ n[3, 4:], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(n[:, :4], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(g.dual_quat_to_matrix(dq[:1])[0], np.eye(4), atol=0)


def test_orthonormalize_and_transform_points(rng):
    R = g.axis_angle_to_matrix(rng.normal(size=3))
    Rn = g.orthonormalize(R + rng.normal(scale=1e-6, size=(3, 3)))
    assert g.is_se3(g.make_se3(Rn, np.zeros(3)))
    T = g.make_se3(R, [1.0, 2.0, 3.0])
    pts = np.c_[rng.normal(size=(10, 3)), rng.uniform(size=(10, 1))].astype(np.float32)
    out = g.transform_points(T, pts)
    np.testing.assert_allclose(out[:, :3], pts[:, :3] @ R.T + [1, 2, 3], atol=1e-5)
    np.testing.assert_array_equal(out[:, 3], pts[:, 3])


def test_core_imports_no_torch_or_matplotlib():
    import subprocess
    import sys

    code = (
        "import sys, eliot_lo.core.geometry, eliot_lo.core;"
        "import pkgutil, importlib;"
        "[importlib.import_module('eliot_lo.core.'+m.name) for m in pkgutil.iter_modules(eliot_lo.core.__path__)];"
        "bad=[m for m in ('torch','matplotlib') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_mean_motion_of_equal_and_opposite_motions():
    T = g.make_se3(g.rot_z(0.03) @ g.rot_x(0.01), [1.0, 0.2, -0.1])
    np.testing.assert_allclose(g.mean_motion(np.stack([T, T, T])), T, atol=1e-12)
    a, b = g.make_se3(g.rot_z(0.02), [1.0, 0, 0]), g.make_se3(g.rot_z(-0.02), [3.0, 0, 0])
    np.testing.assert_allclose(g.mean_motion(np.stack([a, b])), g.make_se3(t=[2.0, 0, 0]), atol=1e-12)
