"""The driven path of a simulated drive, resampled by arc length and extended at both ends."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["ROUTE_STEP", "Route"]

ROUTE_STEP = 1.0  # m between route samples



@dataclass
class Route:
    """The driven path resampled by arc length, extended at both ends.

    ``s`` (M,) arc length, ``xy`` (M, 2), ``z`` (M,) ground height, ``tangent`` / ``normal``
    (M, 2) unit (normal points left), ``driven`` (M,) False on the extensions,
    ``s_frames`` (N,) the arc length of each trajectory frame.
    """

    s: np.ndarray
    xy: np.ndarray
    z: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    driven: np.ndarray
    s_frames: np.ndarray

    @classmethod
    def from_trajectory(cls, T_world_lidar: np.ndarray, mount_height: float, extension: float) -> Route:
        T = np.asarray(T_world_lidar, dtype=np.float64)
        pos = T[:, :2, 3]
        ground = T[:, :3, 3] - mount_height * T[:, :3, 2]
        step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
        s_frames = np.concatenate([[0.0], np.cumsum(step)])
        keep = np.concatenate([[True], step > 1e-6])
        s_k, xy_k, z_k = s_frames[keep], pos[keep], ground[keep, 2]
        length = s_k[-1]

        def heading(Tk: np.ndarray) -> np.ndarray:
            h = Tk[:2, 0]
            n = np.linalg.norm(h)
            return h / n if n > 1e-6 else np.array([1.0, 0.0])

        def slope(Tk: np.ndarray) -> float:
            x = Tk[:3, 0]
            return float(np.clip(x[2] / max(np.linalg.norm(x[:2]), 1e-6), -0.06, 0.06))

        if length > 1.0:
            d0 = xy_k[min(len(xy_k) - 1, np.searchsorted(s_k, 2.0))] - xy_k[0]
            d1 = xy_k[-1] - xy_k[max(0, np.searchsorted(s_k, length - 2.0) - 1)]
            h0 = d0 / np.linalg.norm(d0) if np.linalg.norm(d0) > 1e-6 else heading(T[0])
            h1 = d1 / np.linalg.norm(d1) if np.linalg.norm(d1) > 1e-6 else heading(T[-1])
        else:
            h0, h1 = heading(T[0]), heading(T[-1])
        n_in = max(int(np.ceil(length / ROUTE_STEP)), 1)
        s_in = np.linspace(0.0, length, n_in + 1)
        xy_in = np.stack([np.interp(s_in, s_k, xy_k[:, 0]), np.interp(s_in, s_k, xy_k[:, 1])], axis=1)
        z_in = np.interp(s_in, s_k, z_k)
        n_ext = int(np.ceil(extension / ROUTE_STEP))
        e = ROUTE_STEP * np.arange(n_ext, 0, -1)
        xy_pre = xy_in[0] - e[:, None] * h0
        z_pre = z_in[0] - e * slope(T[0])
        e = ROUTE_STEP * np.arange(1, n_ext + 1)
        xy_post = xy_in[-1] + e[:, None] * h1
        z_post = z_in[-1] + e * slope(T[-1])
        xy = np.concatenate([xy_pre, xy_in, xy_post])
        z = np.concatenate([z_pre, z_in, z_post])
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        driven = np.zeros(len(s), dtype=bool)
        driven[n_ext : n_ext + len(s_in)] = True
        # tangent: central differences over +-2 samples, smoothing the polyline's corners
        k = 2
        padded = np.concatenate([xy[:1].repeat(k, 0), xy, xy[-1:].repeat(k, 0)])
        d = padded[2 * k :] - padded[: -2 * k]
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        tangent = np.where(norm > 1e-9, d / np.maximum(norm, 1e-12), np.array([1.0, 0.0]))
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
        s_offset = s[n_ext]
        return cls(s=s, xy=xy, z=z, tangent=tangent, normal=normal, driven=driven,
                   s_frames=s_frames + s_offset)

    @cached_property
    def tree(self) -> cKDTree:
        """k-d tree over the route samples ``xy``."""
        return cKDTree(self.xy)

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, ground height, tangent and normal at arc lengths ``s`` (interpolated)."""
        s = np.clip(np.asarray(s, dtype=np.float64), self.s[0], self.s[-1])
        xy = np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])], -1)
        z = np.interp(s, self.s, self.z)
        t = np.stack([np.interp(s, self.s, self.tangent[:, 0]), np.interp(s, self.s, self.tangent[:, 1])], -1)
        t /= np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-12)
        n = np.stack([-t[..., 1], t[..., 0]], axis=-1)
        return xy, z, t, n


#: steepest climb (rise over horizontal run) the height-field ground follows faithfully;
#: public roads stay below about 0.3
MAX_CLIMB = 0.3


def steepest_climb(T_world_lidar: np.ndarray, run: float = 5.0) -> tuple[float, int]:
    """The steepest rise over ``run`` metres of horizontal travel along a trajectory
    ``(N, 4, 4)`` -> ``(|dz| / run, frame where it starts)``; ``(0.0, 0)`` for a trajectory
    shorter than ``run``. A climb above :data:`MAX_CLIMB` is no road (KITTI 08's first 100
    ground-truth frames reach 1.5: the car nearly stands while its height drifts)."""
    pos = np.asarray(T_world_lidar, dtype=np.float64)[:, :3, 3]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1))])
    j = np.searchsorted(s, s + run)
    ok = j < len(s)
    if not ok.any():
        return 0.0, 0
    k = np.flatnonzero(ok)
    slope = np.abs(pos[j[k], 2] - pos[k, 2]) / (s[j[k]] - s[k])
    i = int(np.argmax(slope))
    return float(slope[i]), int(k[i])
