"""The spinning LiDAR: ray pattern, returns, noise, dropout, intensity, motion distortion.

One scan is ``num_beams x azimuth_bins`` rays from the sensor origin. Points come out
**ring-major** like KITTI's Velodyne files (all of the top beam first, each ring in firing
order, starting and ending behind the vehicle), in the LiDAR frame of the scan.

Return model, per ray (all choices are :class:`~eliot_lo.sim.config.SensorConfig` settings):

* range: the closest hit, plus the laser's own constant bias and Gaussian noise along the
  ray (``SensorConfig.laser_errors``: a few cm, fixed per ``laser_seed``); lost beyond
  ``max_range`` or before ``min_range``;
* dropout: lost with probability ``dropout``, and always when the incidence angle exceeds
  ``grazing_limit_deg``;
* intensity: ``albedo * (a + (1 - a) cos(incidence))`` (``a = intensity_ambient``, a
  Lambertian term with a floor, since KITTI's reflectance is already roughly range
  normalised), plus Gaussian noise, clipped to ``[0, 1]`` and rounded to 0.01 like KITTI's
  files; ``albedo`` comes from the surface class and the object (see ``surfaces.SURFACE_CLASSES``);
* motion distortion (``motion_distortion=True``): column ``c`` fires at ``t_k + dt_c``
  (``dt_c`` in ``[-T/2, T/2]``, forward-facing at the timestamp) from the pose
  ``T_world_lidar(t_k + dt_c)``, interpolated at constant velocity (rotation vector and
  translation scaled linearly) from the neighbouring frames; each point is reported in the
  sensor frame of its own firing time, as a real sensor does. Off (the default), every ray
  leaves from the scan's pose, i.e. an ideally motion-compensated scan.

Moving vehicles are placed at the scan time (their motion within one sweep is ignored).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eliot_lo.core.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from eliot_lo.sim.config import SensorConfig
from eliot_lo.sim.raycast import make_raycaster
from eliot_lo.sim.world import StreetWorld

__all__ = ["LidarSensor", "Scan", "constant_velocity"]


@dataclass
class Scan:
    """One simulated scan: ``points (N, 4)`` float32 x, y, z, intensity; ``ring (N,)`` beam
    index (0 = top); ``column (N,)`` azimuth column in firing order; ``label (N,)`` surface
    class (``surfaces.SURFACE_CLASSES``); ``instance (N,)`` the car each point hit (0: none)."""

    points: np.ndarray
    ring: np.ndarray
    column: np.ndarray
    label: np.ndarray
    instance: np.ndarray


class LidarSensor:
    """Casts one scan of ``config`` into a :class:`~eliot_lo.sim.world.StreetWorld`."""

    def __init__(self, config: SensorConfig):
        self.config = config
        el = config.elevations()
        az = config.azimuths()
        ce = np.cos(el)[:, None]
        # (beams, columns, 3) unit directions in the LiDAR frame, ring-major when flattened
        se = np.broadcast_to(np.sin(el)[:, None], (len(el), len(az)))
        d = np.stack([ce * np.cos(az)[None], ce * np.sin(az)[None], se], -1)
        self.directions = d.reshape(-1, 3)
        self.directions32 = self.directions.astype(np.float32)
        self.ring = np.repeat(np.arange(len(el), dtype=np.int32), len(az))
        self.column = np.tile(np.arange(len(az), dtype=np.int32), len(el))
        self.time_offsets = config.column_time_offsets()
        self._cos_grazing = np.float32(np.cos(np.deg2rad(config.grazing_limit_deg)))
        # each laser's own range bias and noise level (fixed by the sensor's laser_seed)
        bias, sigma = config.laser_errors()
        self.ray_bias = bias.astype(np.float32)[self.ring]
        self.ray_noise_std = sigma.astype(np.float32)[self.ring]

    @property
    def num_rays(self) -> int:
        return len(self.directions)

    def _column_poses(self, velocity: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Per-column rotation ``(C, 3, 3)`` and translation ``(C, 3)`` of ``T_lidar_k_lidar_c``."""
        rotvec_rate, trans_rate = velocity  # per second, in the scan's LiDAR frame
        dt = self.time_offsets[:, None]
        R = axis_angle_to_matrix(rotvec_rate[None] * dt)
        t = trans_rate[None] * dt
        return R, t

    def scan(
        self,
        world: StreetWorld,
        T_world_lidar: np.ndarray,
        rng: np.random.Generator,
        *,
        time: float | None = None,
        velocity: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Scan:
        """Simulate the scan at pose ``T_world_lidar`` (and ``time`` for moving vehicles).

        ``velocity`` = ``(rotation vector rate (3,), translation rate (3,))`` of the LiDAR in
        its own frame (see :func:`constant_velocity`); used when motion distortion is on.
        """
        cfg = self.config
        T = np.asarray(T_world_lidar, dtype=np.float64)
        scene = world.scene_at(T[:3, 3])
        distort = cfg.motion_distortion and velocity is not None
        n_beams = cfg.num_beams
        if distort:
            R_c, t_c = self._column_poses(velocity)
            R_world = T[:3, :3] @ R_c  # (C, 3, 3)
            o_world = _rotate(t_c, T[:3, :3]) + T[:3, 3]  # (C, 3)
            d = self.directions.reshape(n_beams, -1, 3)
            dirs = np.einsum("cij,bcj->bci", R_world, d).reshape(-1, 3)
            origins = np.tile(o_world - scene.anchor, (n_beams, 1))
        else:
            dirs = _rotate(self.directions32, T[:3, :3].astype(np.float32))
            origins = np.broadcast_to((T[:3, 3] - scene.anchor).astype(np.float32), dirs.shape)
        t_hit, prim, normal = scene.caster.cast(origins, dirs, cfg.max_range)
        dirs = np.asarray(dirs, dtype=np.float32)
        # per-triangle attributes of the closest hit: the static scene's, or a moving vehicle's
        tables = (scene.albedo, scene.cls, scene.loss, scene.inst)
        veh = world.vehicles_at(time, T[:3, 3]) if time is not None else None
        if veh is not None:
            caster = make_raycaster((veh[0] - scene.anchor).astype(np.float32), world.backend, world.threads)
            t2, p2, n2 = caster.cast(origins, dirs, cfg.max_range)
            closer = t2 < t_hit
            t_hit = np.where(closer, t2, t_hit)
            normal = np.where(closer[:, None], n2, normal)
            prim = np.where(closer, p2 + len(scene.albedo), prim)  # vehicle triangles after the scene's
            tables = tuple(np.concatenate([a, v]) for a, v in zip(tables, veh[1:]))
        # the caster already drops hits beyond max_range
        valid = np.flatnonzero(prim >= 0)
        pv = prim[valid]
        albedo, label, loss, inst = (tab[pv] for tab in tables)
        t_v = t_hit[valid]
        n_v = normal[valid]
        d_v = dirs[valid]
        # incidence: |cos| between the ray and the geometric normal
        cos_inc = np.abs(np.einsum("ij,ij->i", n_v, d_v)) / np.maximum(
            np.sqrt(np.einsum("ij,ij->i", n_v, n_v)), np.float32(1e-12)
        )
        apparent = albedo * (cfg.intensity_ambient + (1.0 - cfg.intensity_ambient) * cos_inc)
        # noise is drawn for every ray so a scan's random stream does not depend on the world
        range_noise = rng.standard_normal(self.num_rays, dtype=np.float32)
        lost_draw = rng.random(self.num_rays, dtype=np.float32)
        intensity_noise = rng.standard_normal(self.num_rays, dtype=np.float32)
        r = t_v + (range_noise[valid] * self.ray_noise_std[valid] + self.ray_bias[valid])
        keep = (r >= cfg.min_range) & (cos_inc >= self._cos_grazing) & ~(lost_draw[valid] < cfg.dropout + loss)
        if cfg.detection_reference > 0:
            weak = np.minimum(apparent / cfg.detection_reference, 1.0)
            keep &= t_v <= cfg.max_range * weak**cfg.detection_exponent
        sel = np.flatnonzero(keep)
        idx = valid[sel]
        intensity = apparent[sel] + intensity_noise[idx] * np.float32(cfg.intensity_noise_std)
        np.clip(intensity, 0.0, 1.0, out=intensity)
        if cfg.intensity_decimals is not None:
            intensity = np.round(intensity, cfg.intensity_decimals)
        points = np.empty((len(idx), 4), np.float32)
        # the point in the sensor frame of its firing time: direction * range
        points[:, :3] = self.directions32[idx] * r[sel, None]
        points[:, 3] = intensity
        label, inst = label[sel], inst[sel]
        return Scan(points=points, ring=self.ring[idx], column=self.column[idx], label=label,
                    instance=inst)


def _rotate(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``v @ R.T`` for ``(N, 3)`` vectors without BLAS (whose threads only add overhead at
    this size on a busy machine)."""
    out = v[:, :1] * R[:, 0]
    out += v[:, 1:2] * R[:, 1]
    out += v[:, 2:3] * R[:, 2]
    return out


def constant_velocity(T_world_lidar: np.ndarray, times: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Rotation-vector and translation rates of frame ``k`` in its LiDAR frame (per second).

    Central difference over frames ``k-1`` and ``k+1`` (one-sided at the ends); zero for a
    single frame.
    """
    n = len(T_world_lidar)
    if n < 2:
        return np.zeros(3), np.zeros(3)
    a, b = max(k - 1, 0), min(k + 1, n - 1)
    dt = float(times[b] - times[a])
    if dt <= 0:
        return np.zeros(3), np.zeros(3)
    T_k = T_world_lidar[k]
    # motion from a to b expressed in frame k, halved around k for the rates
    T_k_a = np.linalg.inv(T_k) @ T_world_lidar[a]
    T_k_b = np.linalg.inv(T_k) @ T_world_lidar[b]
    T_a_b = np.linalg.inv(T_k_a) @ T_k_b
    rot_rate = matrix_to_axis_angle(T_a_b[:3, :3]) / dt
    trans_rate = (T_k_b[:3, 3] - T_k_a[:3, 3]) / dt
    return rot_rate, trans_rate
