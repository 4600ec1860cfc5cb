"""Weighted rigid fits of correspondences in numpy (float64), for batches of small problems.

The numpy twins of the network's differentiable pose fits
(:func:`eliot_lo.model.flow.horn_fit`, :func:`eliot_lo.model.flow.point_to_plane_step`):
the same formulas, tested equal. The network calls them in inference on the CPU, where a
fit over a thousand correspondences is some forty array operations and numpy's cost per
operation is a fraction of torch's.

Shapes: ``B`` problems of ``M`` correspondences; ``src`` / ``dst`` / ``normals`` ``(B, M, 3)``,
weights ``w`` ``(B, M)`` (non-negative; only their ratios matter), transforms ``(B, 4, 4)``.
"""

from __future__ import annotations

import numpy as np

from eliot_lo.core.geometry import axis_angle_to_matrix, quat_to_matrix, quat_translation_to_dual_quat

__all__ = ["HORN_MAP", "SKEW_MAP", "cross", "point_to_plane_step", "skew", "weighted_horn"]


def _horn_map() -> np.ndarray:
    """The ``(9, 16)`` map of a flattened correlation matrix ``S`` (row-major ``sxx, sxy,
    ..., szz``) to Horn's symmetric 4x4 matrix ``N``, flattened."""
    terms = {  # (row, column) of the upper triangle -> (sign, index into S)
        (0, 0): ((1, 0), (1, 4), (1, 8)), (0, 1): ((1, 5), (-1, 7)), (0, 2): ((1, 6), (-1, 2)),
        (0, 3): ((1, 1), (-1, 3)), (1, 1): ((1, 0), (-1, 4), (-1, 8)), (1, 2): ((1, 1), (1, 3)),
        (1, 3): ((1, 6), (1, 2)), (2, 2): ((-1, 0), (1, 4), (-1, 8)), (2, 3): ((1, 5), (1, 7)),
        (3, 3): ((-1, 0), (-1, 4), (1, 8)),
    }  # fmt: skip
    H = np.zeros((9, 4, 4))
    for (i, j), entries in terms.items():
        for sign, k in entries:
            H[k, i, j] = H[k, j, i] = sign
    return H.reshape(9, 16)


#: Horn's 4x4 matrix from the flattened correlation: ``N.flatten() = S.flatten() @ HORN_MAP``
HORN_MAP = _horn_map()


#: ``skew(v).reshape(..., 9) = v @ SKEW_MAP``
SKEW_MAP = np.zeros((3, 9))
for _k, _i, _sign in ((2, 1, -1.0), (1, 2, 1.0), (2, 3, 1.0), (0, 5, -1.0), (1, 6, -1.0), (0, 7, 1.0)):
    SKEW_MAP[_k, _i] = _sign


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``(..., 3, 3)`` of vectors ``(..., 3)``: ``skew(v) @ x = v x x``."""
    v = np.asarray(v, dtype=np.float64)
    return (v @ SKEW_MAP).reshape(v.shape[:-1] + (3, 3))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis (size 3): ``np.cross``'s values at a fraction of its
    overhead for the arrays of a fit."""
    a1, a2, a3 = np.moveaxis(a, -1, 0)
    b1, b2, b3 = np.moveaxis(b, -1, 0)
    return np.stack([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1], axis=-1)


def weighted_horn(src: np.ndarray, dst: np.ndarray, w: np.ndarray, eps: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """``(T (B, 4, 4), dq (B, 8))`` minimising ``sum_i w_i |R src_i + t - dst_i|^2`` by Horn's
    closed form (J. Opt. Soc. Am. A, 1987): the rotation quaternion is the eigenvector of the
    largest eigenvalue of the symmetric 4x4 matrix ``N`` of the weighted correlation; ``dq``
    is the dual quaternion of that quaternion (``w >= 0``) and ``t``."""
    src, dst, w = (np.asarray(a, dtype=np.float64) for a in (src, dst, w))
    T = np.tile(np.eye(4), (len(src), 1, 1))
    dq = np.empty((len(src), 8))
    for b in range(len(src)):  # one problem at a time: a few dozen operations on 2-D arrays
        wn = w[b] / max(w[b].sum(), eps)  # M
        cs, cd = wn @ src[b], wn @ dst[b]  # 3
        a = src[b] - cs
        a *= wn[:, None]
        S = a.T @ (dst[b] - cd)  # S_ij = sum w a_i b_j
        q = np.linalg.eigh((S.reshape(9) @ HORN_MAP).reshape(4, 4))[1][:, -1]  # (w, x, y, z): src -> dst
        if q[0] < 0:
            q = -q
        R = quat_to_matrix(q)
        t = cd - R @ cs
        T[b, :3, :3], T[b, :3, 3] = R, t
        dq[b] = quat_translation_to_dual_quat(q, t)
    return T, dq


def point_to_plane_step(T: np.ndarray, src: np.ndarray, dst: np.ndarray, normals: np.ndarray, w: np.ndarray,
                        point_weight: float) -> np.ndarray:  # fmt: skip
    """One Gauss-Newton step on ``sum_i w_i [(n_i . r_i)^2 + point_weight |r_i|^2]``,
    ``r_i = T src_i - dst_i``, with the left update ``R <- exp(omega) R``, ``t <- exp(omega) t
    + v`` for the step ``xi = (omega, v)``; a damping of 1e-9 of the normal matrix's trace
    keeps it invertible where no correspondence constrains a direction.

    The point-to-plane rows have the Jacobian ``[y_i x n_i, n_i]`` (``y_i = T src_i``); the
    point-to-point term's normal equations (Jacobian ``[-[y_i]x, I]``) are summed in closed
    form from the weighted moments of ``y``, without a Jacobian per point.
    """
    T, src, dst, n, w = (np.asarray(a, dtype=np.float64) for a in (T, src, dst, normals, w))
    out = T.copy()
    eye3 = np.eye(3)
    for b in range(len(T)):  # one problem at a time: a few dozen operations on 2-D arrays
        R, t = T[b, :3, :3], T[b, :3, 3]
        y = src[b] @ R.T + t  # M x 3
        r = y - dst[b]
        wn = w[b] / max(w[b].sum(), 1e-12)  # M
        J = np.concatenate([cross(y, n[b]), n[b]], axis=1)  # M x 6: d(n.r)/d(omega, v)
        Jw = (J * wn[:, None]).T  # 6 x M
        A = Jw @ J
        g = Jw @ (n[b] * r).sum(axis=1)  # 6
        if point_weight > 0:
            wy = wn @ y  # 3
            yy = (y * wn[:, None]).T @ y  # 3 x 3
            Sy = skew(wy)
            P = np.block([[np.trace(yy) * eye3 - yy, Sy], [-Sy, wn.sum() * eye3]])
            A = A + point_weight * P
            g = g + point_weight * np.concatenate([wn @ cross(y, r), wn @ r])
        A = A + 1e-9 * max(np.trace(A), 1e-12) * np.eye(6)
        xi = -np.linalg.solve(A, g)  # 6
        Rd = axis_angle_to_matrix(xi[:3])
        out[b, :3, :3] = Rd @ R
        out[b, :3, 3] = Rd @ t + xi[3:]
    return out
