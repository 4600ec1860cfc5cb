"""Rigid pairs of the test street (``_helpers_street.street_cloud``) for the model tests."""

from __future__ import annotations

import numpy as np
import torch

from eliot_lo.core import geometry as G

from _helpers_street import street_cloud


def random_motion(rng: np.random.Generator, max_t: float = 1.0, max_yaw: float = 0.1) -> np.ndarray:
    """A small vehicle-like ``T_P_Q``: translation up to ``max_t`` m, yaw up to ``max_yaw`` rad."""
    R = G.rot_z(rng.uniform(-max_yaw, max_yaw)) @ G.rot_x(rng.uniform(-0.02, 0.02))
    return G.make_se3(R, rng.uniform(-max_t, max_t, 3) * np.array([1.0, 0.5, 0.1]))


def rigid_pairs(rng: np.random.Generator, count: int, n: int):
    """``count`` pairs (P, Q) of one cloud moved rigidly: ``Q = inv(T_P_Q) P`` (LiDAR frame Q).

    Returns torch ``points_p [count, n, 4]``, ``points_q``, ``dq_gt [count, 8]``, ``T_P_Q``.
    """
    cloud = street_cloud(rng, n)
    ps, qs, Ts = [], [], []
    for _ in range(count):
        T_P_Q = random_motion(rng)
        ps.append(cloud)
        qs.append(G.transform_points(G.inverse(T_P_Q), cloud).astype(np.float32))
        Ts.append(T_P_Q)
    Ts = np.stack(Ts)
    dq = torch.from_numpy(G.matrix_to_dual_quat(Ts)).float()
    return torch.from_numpy(np.stack(ps)), torch.from_numpy(np.stack(qs)), dq, Ts
