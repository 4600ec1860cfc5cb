"""Pair augmentation for learned odometry, in the lineage of DeepCLR.

DeepCLR (Horn, Engel, Dietmayer, "DeepCLR: Correspondence-Less Architecture for Deep
End-to-End Point Cloud Registration", IROS 2020) trains on KITTI pairs with added point
noise and random extra rigid motions; ELiOT (Lee, Nam, Shim) follows that training setup.
The three operations here act on a pair ``(P, Q)`` with label ``T_P_Q`` (maps Q points
into P) and keep the label consistent with the points:

* :func:`perturb_q` applies ``T_pert`` to the points of Q: ``q' = T_pert @ q``. A point
  ``x`` of Q is ``x' = T_pert x`` in Q', so ``p = T_P_Q x = T_P_Q inv(T_pert) x'`` and the
  new label is ``T_P_Q' = T_P_Q @ inv(T_pert)``.
* :func:`perturb_p` applies ``T_pert`` to P: ``T_P'_Q = T_pert @ T_P_Q``.
* :func:`yaw_pair` rotates both clouds by the same ``R``: ``T_P'_Q' = R @ T_P_Q @ inv(R)``.
* :func:`remount_pair` moves both clouds by the same ``S`` (a sensor mounted higher or lower
  and tilted): ``T_P'_Q' = S @ T_P_Q @ inv(S)``, as the yaw.
* :func:`mirror_pair` reflects both clouds in the LiDAR's x-z plane (``y -> -y``, ``M``):
  ``T_P'_Q' = M @ T_P_Q @ M``, a proper motion again (``M`` is its own inverse). The pair
  of the mirrored street: traffic on the other side, turns the other way, the sweep turning
  the other way. A network that saw only right-hand traffic can learn a yaw that leans
  with the side the near structure is on; mirrored pairs cancel that lean.
* :func:`point_noise` adds clipped Gaussian noise to the coordinates (label unchanged).

Everything is numpy (float32 points, float64 transforms) and draws from an explicit
``numpy.random.Generator`` (seeded per ``(seed, epoch, index)`` by the pair dataset).
"""

from __future__ import annotations

import numpy as np

from eliot_lo.core.geometry import axis_angle_to_matrix, inverse, make_se3, rot_z, transform_points
from eliot_lo.train.config import AugmentConfig

__all__ = [
    "PairAugmenter",
    "perturb_p",
    "perturb_q",
    "point_noise",
    "random_rigid_motion",
    "mirror_pair",
    "remount_pair",
    "yaw_pair",
]


def random_rigid_motion(
    rng: np.random.Generator, max_rotation_rad: float, max_translation: float
) -> np.ndarray:
    """A random ``(4, 4)`` motion: axis uniform on the sphere, angle uniform in
    ``[0, max_rotation_rad]``, translation uniform in ``[-max_translation, max_translation]^3``."""
    axis = rng.normal(size=3)
    axis /= max(np.linalg.norm(axis), 1e-12)
    angle = rng.uniform(0.0, max_rotation_rad)
    t = rng.uniform(-max_translation, max_translation, size=3)
    return make_se3(axis_angle_to_matrix(axis * angle), t)


def perturb_q(
    points_q: np.ndarray, T_p_q: np.ndarray, T_pert: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``q' = T_pert @ q`` and the matching label ``T_P_Q' = T_P_Q @ inv(T_pert)``."""
    return transform_points(T_pert, points_q), T_p_q @ inverse(T_pert)


def perturb_p(
    points_p: np.ndarray, T_p_q: np.ndarray, T_pert: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``p' = T_pert @ p`` and the matching label ``T_P'_Q = T_pert @ T_P_Q``."""
    return transform_points(T_pert, points_p), T_pert @ T_p_q


def yaw_pair(
    points_p: np.ndarray, points_q: np.ndarray, T_p_q: np.ndarray, yaw: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotate both clouds about the LiDAR z axis by ``yaw``; label ``R @ T_P_Q @ inv(R)``."""
    R = make_se3(rot_z(yaw))
    return transform_points(R, points_p), transform_points(R, points_q), R @ T_p_q @ inverse(R)


def remount_pair(
    points_p: np.ndarray, points_q: np.ndarray, T_p_q: np.ndarray, S: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both clouds seen from a sensor moved by ``inv(S)`` (points ``S @ x``); label
    ``S @ T_P_Q @ inv(S)``. With ``S`` a height offset and a small roll / pitch, the pair of
    a sensor mounted at another height and tilt on the same vehicle."""
    return transform_points(S, points_p), transform_points(S, points_q), S @ T_p_q @ inverse(S)


_MIRROR = np.diag([1.0, -1.0, 1.0, 1.0])


def mirror_pair(
    points_p: np.ndarray, points_q: np.ndarray, T_p_q: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both clouds with ``y -> -y`` (other columns kept); label ``M @ T_P_Q @ M``,
    ``M = diag(1, -1, 1, 1)``."""
    def flip(x: np.ndarray) -> np.ndarray:
        out = np.array(x, dtype=np.float32, copy=True)
        out[:, 1] = -out[:, 1]
        return out

    return flip(points_p), flip(points_q), _MIRROR @ np.asarray(T_p_q, dtype=np.float64) @ _MIRROR


def point_noise(points: np.ndarray, std: float, clip: float, rng: np.random.Generator) -> np.ndarray:
    """Add ``N(0, std^2)`` noise, clipped to ``[-clip, clip]``, to x, y, z (intensity kept)."""
    out = np.array(points, dtype=np.float32, copy=True)
    if std <= 0.0 or len(out) == 0:
        return out
    noise = rng.normal(0.0, std, size=(len(out), 3))
    if clip > 0.0:
        noise = np.clip(noise, -clip, clip)
    out[:, :3] += noise.astype(np.float32)
    return out


class PairAugmenter:
    """Apply :class:`~eliot_lo.train.config.AugmentConfig` to a pair.

    Order: rigid perturbation of one cloud, then the shared yaw, the shared mount change,
    the mirror, then point noise (noise is
    a sensor effect and does not change the label). ``__call__(p, q, T_p_q, rng)`` returns
    ``(p', q', T_p'_q')``; the caller owns the generator (the pair dataset seeds it by
    ``(seed, epoch, index)``).
    """

    def __init__(self, cfg: AugmentConfig):
        self.cfg = cfg

    def __call__(
        self, points_p: np.ndarray, points_q: np.ndarray, T_p_q: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cfg = self.cfg
        T = np.asarray(T_p_q, dtype=np.float64)
        p, q = points_p, points_q
        if not cfg.enabled:
            return p, q, T
        if cfg.perturb_prob > 0.0 and rng.uniform() < cfg.perturb_prob:
            T_pert = random_rigid_motion(
                rng, np.deg2rad(cfg.perturb_max_rotation_deg), cfg.perturb_max_translation
            )
            which = cfg.perturb_cloud if cfg.perturb_cloud != "either" else ("p", "q")[int(rng.integers(2))]
            if which == "q":
                q, T = perturb_q(q, T, T_pert)
            else:
                p, T = perturb_p(p, T, T_pert)
        if cfg.yaw_prob > 0.0 and rng.uniform() < cfg.yaw_prob:
            yaw = rng.uniform(-np.deg2rad(cfg.yaw_max_deg), np.deg2rad(cfg.yaw_max_deg))
            p, q, T = yaw_pair(p, q, T, yaw)
        if cfg.mount_prob > 0.0 and rng.uniform() < cfg.mount_prob:
            tilt = np.deg2rad(cfg.mount_max_tilt_deg)
            R = axis_angle_to_matrix(np.array([rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), 0.0]))
            S = make_se3(R, np.array([0.0, 0.0, rng.uniform(-cfg.mount_max_height, cfg.mount_max_height)]))
            p, q, T = remount_pair(p, q, T, S)
        if cfg.mirror_prob > 0.0 and rng.uniform() < cfg.mirror_prob:
            p, q, T = mirror_pair(p, q, T)
        p = point_noise(p, cfg.point_noise_std, cfg.point_noise_clip, rng)
        q = point_noise(q, cfg.point_noise_std, cfg.point_noise_clip, rng)
        return p, q, T
