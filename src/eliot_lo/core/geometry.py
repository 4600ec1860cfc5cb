"""SE(3), rotations and dual quaternions in numpy.

Conventions used everywhere in eliot-lo:

* A rigid transform is a homogeneous ``(..., 4, 4)`` float64 array. ``T_a_b`` maps
  coordinates of frame ``b`` into frame ``a``: ``p_a = T_a_b @ p_b``. Products read as
  chains: ``T_a_c = T_a_b @ T_b_c``.
* A trajectory is ``T_world_lidar`` per frame. The motion between frames ``k`` and ``k+1``
  is ``T_k_kp1 = inv(T_world_k) @ T_world_kp1`` (:func:`relative`), and poses are chained
  as ``T_world_kp1 = T_world_k @ T_k_kp1`` (:func:`accumulate`).
* Quaternions are Hamilton, ordered ``(w, x, y, z)``.
* A unit dual quaternion is 8 numbers ``(qr_w, qr_x, qr_y, qr_z, qd_w, qd_x, qd_y, qd_z)``
  with ``q = qr + eps qd`` and ``qd = 0.5 * (0, t) * qr`` (DeepCLR and ELiOT's head).
  ``q`` and ``-q`` are the same motion; the canonical form has ``qr_w >= 0``.

All functions accept leading batch dimensions.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "make_se3",
    "to_4x4",
    "inverse",
    "compose",
    "relative",
    "accumulate",
    "relative_motions",
    "transform_points",
    "range_mask",
    "voxel_keys",
    "rotation_angle",
    "orthonormalize",
    "is_se3",
    "rot_x",
    "rot_y",
    "rot_z",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "quat_multiply",
    "quat_conjugate",
    "quat_normalize",
    "quat_to_matrix",
    "matrix_to_quat",
    "dual_quat_multiply",
    "dual_quat_conjugate",
    "dual_quat_normalize",
    "dual_quat_canonical",
    "matrix_to_dual_quat",
    "quat_translation_to_dual_quat",
    "dual_quat_to_matrix",
    "dual_quat_translation",
]


# --------------------------------------------------------------------------- SE(3)


def make_se3(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Build ``(..., 4, 4)`` transforms from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    if R is None and t is None:
        return np.eye(4)
    if R is None:
        t = np.asarray(t, dtype=np.float64)
        R = np.broadcast_to(np.eye(3), t.shape[:-1] + (3, 3))
    R = np.asarray(R, dtype=np.float64)
    if t is None:
        t = np.zeros(R.shape[:-2] + (3,))
    t = np.asarray(t, dtype=np.float64)
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def to_4x4(T: np.ndarray) -> np.ndarray:
    """``(..., 3, 4)`` rigid transforms completed with the row ``[0, 0, 0, 1]`` (float64);
    ``(..., 4, 4)`` pass through (as float64). The one completion (KITTI text, metrics)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (3, 4):
        return T
    bottom = np.broadcast_to([0.0, 0.0, 0.0, 1.0], (*T.shape[:-2], 1, 4))
    return np.concatenate([T, bottom], axis=-2)


def inverse(T: np.ndarray) -> np.ndarray:
    """Closed-form inverse of rigid transforms: ``inv([R t]) = [R^T, -R^T t]``."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_se3(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def compose(*Ts: np.ndarray) -> np.ndarray:
    """Left-to-right product ``Ts[0] @ Ts[1] @ ...`` (broadcasting over batches)."""
    if not Ts:
        return np.eye(4)
    out = np.asarray(Ts[0], dtype=np.float64)
    for T in Ts[1:]:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def relative(T_world_a: np.ndarray, T_world_b: np.ndarray) -> np.ndarray:
    """``T_a_b = inv(T_world_a) @ T_world_b``: the motion from frame ``a`` to frame ``b``."""
    return inverse(T_world_a) @ np.asarray(T_world_b, dtype=np.float64)


def relative_motions(T_world_lidar: np.ndarray) -> np.ndarray:
    """Frame-to-frame motions ``T_k_kp1`` of a trajectory ``(N, 4, 4)`` -> ``(N-1, 4, 4)``."""
    T = np.asarray(T_world_lidar, dtype=np.float64)
    return relative(T[:-1], T[1:])


def accumulate(T_k_kp1: np.ndarray, T_world_first: np.ndarray | None = None) -> np.ndarray:
    """Chain relative motions ``(N, 4, 4)`` into ``N + 1`` poses ``T_world_lidar``.

    ``T_world_{k+1} = T_world_k @ T_k_kp1``, starting at ``T_world_first`` (identity).
    """
    rel = np.asarray(T_k_kp1, dtype=np.float64).reshape(-1, 4, 4)
    poses = np.empty((len(rel) + 1, 4, 4))
    poses[0] = np.eye(4) if T_world_first is None else T_world_first
    for k, T in enumerate(rel):
        poses[k + 1] = poses[k] @ T
    return poses


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply ``T_a_b`` (4x4) to points ``(N, 3+)``; extra columns (intensity) pass through."""
    points_b = np.asarray(points_b)
    out = points_b.copy()
    xyz = points_b[:, :3].astype(np.float64)
    out[:, :3] = xyz @ T_a_b[:3, :3].T + T_a_b[:3, 3]
    return out


def range_mask(
    xyz: np.ndarray, min_range: float | None = None, max_range: float | None = None, *, squared: bool = False
) -> np.ndarray:
    """The range crop, the one in eliot-lo: ``(N,)`` bool, True where ``min_range <= |xyz| <=
    max_range`` (bounds included; ``None``: no such bound; a NaN range is dropped by a bound).

    ``squared=False`` compares ``np.linalg.norm(xyz, axis=1)`` (in ``xyz``'s dtype) with the
    bounds (the training cache's :class:`~eliot_lo.train.data.ScanPreprocessor` and the
    classic baselines' :func:`~eliot_lo.odometry.classic.crop_range`); ``squared=True`` the
    squared norm (``einsum``, no square root) with the squared bounds
    (:func:`~eliot_lo.model.preprocess.prepare_scan`, once per streamed frame). Both keep
    the same points except within float rounding of a bound; each caller keeps its own form
    so that its results stay bit-identical to what they were."""
    r = np.einsum("ij,ij->i", xyz, xyz) if squared else np.linalg.norm(xyz, axis=1)
    keep = np.ones(len(r), dtype=bool)
    if min_range is not None:
        keep &= r >= (min_range * min_range if squared else min_range)
    if max_range is not None:
        keep &= r <= (max_range * max_range if squared else max_range)
    return keep


def voxel_keys(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
    """``(N,)`` int64: the cube ``floor(xyz / voxel_size)`` of each point (computed in
    ``xyz``'s dtype), its integer coordinates offset by 2^20 and packed in 21 bits each, so
    equal keys are equal cubes (coordinates within +-2^20 cubes: +-315 km at 0.3 m)."""
    cell = np.floor(xyz / voxel_size).astype(np.int64) + (1 << 20)
    return (cell[:, 0] << 42) | (cell[:, 1] << 21) | cell[:, 2]


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle in radians, as the KITTI devkit computes it.

    ``acos(max(min(0.5 * (trace(R) - 1), 1), -1))``. Accepts ``(..., 3, 3)`` or
    ``(..., 4, 4)`` (the rotation block is used).
    """
    R = np.asarray(R, dtype=np.float64)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    d = np.clip(0.5 * (tr - 1.0), -1.0, 1.0)
    return np.arccos(d)


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD projection onto SO(3))."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones(U.shape[:-1])
    D[..., -1] = d
    return (U * D[..., None, :]) @ Vt


def is_se3(T: np.ndarray, atol: float = 1e-6) -> bool:
    """True when every ``T`` is a proper rigid transform."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[..., :3, :3]
    eye = np.broadcast_to(np.eye(3), R.shape)
    ok_rot = np.allclose(np.swapaxes(R, -1, -2) @ R, eye, atol=atol)
    ok_det = np.allclose(np.linalg.det(R), 1.0, atol=atol)
    ok_last = np.allclose(T[..., 3, :], [0.0, 0.0, 0.0, 1.0], atol=atol)
    return bool(ok_rot and ok_det and ok_last)


# --------------------------------------------------------------------------- rotations


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    if axis == 1:  # rotation about y: [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        R[..., i, j] = s
        R[..., j, i] = -s
    else:
        R[..., i, j] = -s
        R[..., j, i] = s
    return R


def rot_x(angle) -> np.ndarray:
    """Rotation about x by ``angle`` radians."""
    return _rot(0, angle)


def rot_y(angle) -> np.ndarray:
    """Rotation about y by ``angle`` radians."""
    return _rot(1, angle)


def rot_z(angle) -> np.ndarray:
    """Rotation about z (yaw in the LiDAR frame) by ``angle`` radians."""
    return _rot(2, angle)


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vectors ``(..., 3)`` (axis * angle) -> ``(..., 3, 3)``."""
    v = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(v, axis=-1)
    small = theta < 1e-12
    k = v / np.where(small, 1.0, theta)[..., None]
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    s = np.sin(theta)[..., None, None]
    c = (1.0 - np.cos(theta))[..., None, None]
    return np.eye(3) + s * K + c * (K @ K)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """Rotation matrices -> rotation vectors, via the (numerically stable) quaternion."""
    q = matrix_to_quat(R)
    w = np.clip(q[..., 0], -1.0, 1.0)
    xyz = q[..., 1:]
    n = np.linalg.norm(xyz, axis=-1)
    angle = 2.0 * np.arctan2(n, w)
    scale = np.where(n < 1e-12, 2.0, angle / np.where(n < 1e-12, 1.0, n))
    return xyz * scale[..., None]


# --------------------------------------------------------------------------- quaternions


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of ``(w, x, y, z)`` quaternions."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """``(w, -x, -y, -z)``."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with ``w >= 0``."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit ``(w, x, y, z)`` quaternions -> rotation matrices (normalises first)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (``3x3`` or the block of ``4x4``) -> unit quaternions with ``w >= 0``.

    Shepperd's method: the largest of ``w, x, y, z`` is recovered from the diagonal first,
    so the result is accurate for every angle including 180 degrees. The symmetric table
    ``K`` below holds ``4 c q`` in its row for the component ``c``: the row of the largest
    ``|c|`` (the largest diagonal entry, ``4 c^2``), normalised, is ``q``.
    """
    R = np.asarray(R, dtype=np.float64)[..., :3, :3]
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.moveaxis(R, (-2, -1), (0, 1))
    a, b, c = m21 - m12, m02 - m20, m10 - m01
    d, e, f = m01 + m10, m02 + m20, m12 + m21
    K = np.stack([
        1 + m00 + m11 + m22, a, b, c,
        a, 1 + m00 - m11 - m22, d, e,
        b, d, 1 - m00 + m11 - m22, f,
        c, e, f, 1 - m00 - m11 + m22,
    ], axis=-1).reshape(R.shape[:-2] + (4, 4))  # fmt: skip
    best = np.argmax(np.diagonal(K, axis1=-2, axis2=-1), axis=-1)
    return quat_normalize(np.take_along_axis(K, best[..., None, None], axis=-2)[..., 0, :])


# --------------------------------------------------------------------------- dual quaternions


def dual_quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Product of dual quaternions: ``(ar + eps ad)(br + eps bd) = ar br + eps (ar bd + ad br)``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ar, ad = a[..., :4], a[..., 4:]
    br, bd = b[..., :4], b[..., 4:]
    return np.concatenate(
        [quat_multiply(ar, br), quat_multiply(ar, bd) + quat_multiply(ad, br)], axis=-1
    )


def dual_quat_conjugate(dq: np.ndarray) -> np.ndarray:
    """Quaternion conjugate of both parts; for unit dual quaternions this is the inverse motion."""
    dq = np.asarray(dq, dtype=np.float64)
    return np.concatenate([quat_conjugate(dq[..., :4]), quat_conjugate(dq[..., 4:])], axis=-1)


def dual_quat_canonical(dq: np.ndarray) -> np.ndarray:
    """Pick the sign of ``q`` / ``-q`` so that the real part has ``w >= 0``."""
    dq = np.asarray(dq, dtype=np.float64)
    return np.where(dq[..., :1] < 0.0, -dq, dq)


def dual_quat_normalize(dq: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Project onto unit dual quaternions: ``|qr| = 1``, ``qr . qd = 0``, ``qr_w >= 0``.

    Both parts are divided by ``|qr|``; then the component of ``qd`` along ``qr`` (which a
    unit dual quaternion cannot have) is removed. A real part with ``|qr| < eps`` carries
    no rotation and would blow ``qd`` up by ``1 / |qr|``; it is replaced by the identity
    ``qr = (1, 0, 0, 0), qd = 0``, so the result is always a unit dual quaternion (the
    same guard as :func:`eliot_lo.model.geometry_torch.dual_quat_normalize`).
    """
    dq = np.asarray(dq, dtype=np.float64)
    n2 = np.sum(dq[..., :4] * dq[..., :4], axis=-1, keepdims=True)
    small = n2 < eps * eps
    n = np.sqrt(np.where(small, 1.0, n2))
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    qr = np.where(small, identity, dq[..., :4] / n)
    qd = np.where(small, 0.0, dq[..., 4:] / n)
    qd = qd - np.sum(qr * qd, axis=-1, keepdims=True) * qr
    return dual_quat_canonical(np.concatenate([qr, qd], axis=-1))


def matrix_to_dual_quat(T: np.ndarray) -> np.ndarray:
    """Rigid transforms ``(..., 4, 4)`` -> canonical unit dual quaternions ``(..., 8)``."""
    T = np.asarray(T, dtype=np.float64)
    return quat_translation_to_dual_quat(matrix_to_quat(T[..., :3, :3]), T[..., :3, 3])


def quat_translation_to_dual_quat(qr: np.ndarray, t: np.ndarray) -> np.ndarray:
    """A unit rotation quaternion ``(..., 4)`` (``w >= 0``) and a translation ``(..., 3)``
    -> the dual quaternion ``(..., 8)`` of "rotate, then translate": ``qd = 0.5 (0, t) qr``."""
    qr, t = np.asarray(qr, dtype=np.float64), np.asarray(t, dtype=np.float64)
    tq = np.concatenate([np.zeros(t.shape[:-1] + (1,)), t], axis=-1)
    return np.concatenate([qr, 0.5 * quat_multiply(tq, qr)], axis=-1)


def dual_quat_translation(dq: np.ndarray) -> np.ndarray:
    """Translation ``t = 2 qd qr*`` (vector part) of unit dual quaternions."""
    dq = np.asarray(dq, dtype=np.float64)
    return 2.0 * quat_multiply(dq[..., 4:], quat_conjugate(dq[..., :4]))[..., 1:]


def dual_quat_to_matrix(dq: np.ndarray) -> np.ndarray:
    """Dual quaternions ``(..., 8)`` -> rigid transforms; normalises first."""
    dq = dual_quat_normalize(dq)
    return make_se3(quat_to_matrix(dq[..., :4]), dual_quat_translation(dq))


def mean_motion(T: np.ndarray) -> np.ndarray:
    """The mean of rigid motions ``(M, 4, 4)``: the mean translation and the rotation of the
    mean rotation vector (close enough to the Karcher mean for frame-to-frame rotations)."""
    T = np.asarray(T, dtype=np.float64)
    rv = matrix_to_axis_angle(T[:, :3, :3]).mean(axis=0)
    return make_se3(axis_angle_to_matrix(rv), T[:, :3, 3].mean(axis=0))
