"""The zones along the route and the ground: a height field with road, sidewalk and terrain.

* :func:`plan_zones` cuts the route into zones (``WorldConfig.zone_length``) whose kind
  (urban, residential, open road as in KITTI 01) is drawn from ``zone_weights``; a zone the
  ego drives through faster than ``highway_speed`` is an open road. Each zone draws its road
  half width and sidewalk width; per route sample they are blended across zone borders.
* :class:`Ground` answers the height at any point: a Gaussian-weighted mean (sigma
  ``GROUND_SIGMA``) of the route's ground heights nearest to it, plus a smooth sum-of-sines
  relief off the road (zero within 3 m of the road edge, growing to the zone's
  ``terrain_roughness``), plus grass: per-vertex height noise (``verge_noise``) from a hash
  of the ``ground_cell`` grid vertex, so neighbouring tiles agree.

Pure numpy and scipy; nothing here meshes or ray-casts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eliot_lo.sim.config import WorldConfig
from eliot_lo.sim.route import Route
from eliot_lo.sim.surfaces import ROAD, SIDEWALK, TERRAIN

__all__ = ["GROUND_SIGMA", "Ground", "ZonePlan", "grid_noise", "plan_zones"]

GROUND_SIGMA = 3.0  # m, smoothing of the route height into the ground


@dataclass
class ZonePlan:
    """The zones along a route.

    ``bounds`` (Z + 1,) arc lengths of the zone borders, ``names`` (Z,) their kinds,
    ``zone_road_hw`` / ``zone_sidewalk`` (Z,) each zone's road half width and sidewalk width;
    per route sample (M,): ``zone_of_sample``, and blended across borders ``road_hw``,
    ``lane_shift`` (road centre left of the driven path), ``sidewalk``, then ``roughness`` and
    ``verge_noise`` (not blended).
    """

    bounds: np.ndarray
    names: list[str]
    zone_road_hw: np.ndarray
    zone_sidewalk: np.ndarray
    zone_of_sample: np.ndarray
    road_hw: np.ndarray
    lane_shift: np.ndarray
    sidewalk: np.ndarray
    roughness: np.ndarray
    verge_noise: np.ndarray


def plan_zones(route: Route, times: np.ndarray, cfg: WorldConfig, rng: np.random.Generator) -> ZonePlan:
    """Cut ``route`` (driven at ``times``, one per frame) into zones, drawing from ``rng``."""
    kinds = list(cfg.zone_weights)
    p = np.array([cfg.zone_weights[k] for k in kinds], dtype=np.float64)
    p /= p.sum()
    bounds, names = [0.0], []
    total = route.s[-1]
    s_f = route.s_frames
    if len(s_f) > 1:
        dt = np.maximum(np.diff(times), 1e-3)
        v = np.diff(s_f) / dt
        v = np.append(v, v[-1])
    else:
        v = np.zeros(1)
    while bounds[-1] < total:
        first = not names
        length = rng.uniform(*cfg.zone_length) + (s_f[0] if first else 0.0)
        u = rng.random()
        # the ego's mean speed along the zone (nearest frame for the extensions)
        lo, hi = np.searchsorted(s_f, [bounds[-1], bounds[-1] + length])
        speed = v[lo:hi].mean() if hi > lo else v[min(lo, len(v) - 1)]
        if cfg.highway_speed is not None and speed >= cfg.highway_speed and "open" in cfg.zones:
            kind = "open"  # fast driving: a highway-like stretch, as in KITTI 01
        elif first and cfg.first_zone is not None:
            kind = cfg.first_zone  # the first zone covers the rear extension too
        else:
            kind = kinds[min(int(np.searchsorted(np.cumsum(p), u, side="right")), len(kinds) - 1)]
        names.append(kind)
        bounds.append(bounds[-1] + length)
    zone_bounds = np.asarray(bounds)
    zone_road_hw = np.array([rng.uniform(*cfg.zones[k].road_half_width) for k in names])
    zone_of_sample = np.clip(np.searchsorted(zone_bounds, route.s, side="right") - 1, 0, len(names) - 1)
    zone_sidewalk = np.array([rng.uniform(*cfg.zones[k].sidewalk_width) for k in names])

    def blend(per_zone: np.ndarray) -> np.ndarray:
        """Per route sample, blended across zone borders over ~20 m."""
        v = per_zone[zone_of_sample]
        padded = np.concatenate([np.full(10, v[0]), v, np.full(10, v[-1])])
        return np.convolve(padded, np.ones(21) / 21.0, mode="valid")

    return ZonePlan(
        bounds=zone_bounds,
        names=names,
        zone_road_hw=zone_road_hw,
        zone_sidewalk=zone_sidewalk,
        zone_of_sample=zone_of_sample,
        road_hw=blend(zone_road_hw),
        lane_shift=blend(np.array([cfg.zones[k].lane_shift for k in names])),
        sidewalk=blend(zone_sidewalk),
        roughness=np.array([cfg.zones[k].terrain_roughness for k in names])[zone_of_sample],
        verge_noise=np.array([cfg.zones[k].verge_noise for k in names])[zone_of_sample],
    )


def grid_noise(ij: np.ndarray, seed: int) -> np.ndarray:
    """Roughly standard-normal noise ``(P,)`` that depends only on the integer grid vertex
    ``ij`` ``(P, 2)`` and ``seed`` (a splitmix64 hash), so that tiles sharing a vertex agree."""
    with np.errstate(over="ignore"):
        h = (ij[:, 0].astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
             ^ ij[:, 1].astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
             ^ np.uint64(seed * 0x165667B19E3779F9 % 2**64))
        h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        h = h ^ (h >> np.uint64(31))
    mask = np.uint64(0x1FFFFF)
    u = sum(((h >> np.uint64(21 * k)) & mask).astype(np.float64) for k in range(3)) / float(0x1FFFFF)
    return (u - 1.5) * 2.0  # sum of three uniforms: mean 0, sigma 1


class Ground:
    """The ground height field of one world: ``Ground(route, zones, ground_cell, seed, rng)``
    (``rng`` draws the relief), then :meth:`height`."""

    def __init__(self, route: Route, zones: ZonePlan, ground_cell: float, seed: int,
                 rng: np.random.Generator):
        self.route = route
        self.zones = zones
        self.cell = ground_cell
        self.seed = seed
        n = 6
        wavelength = rng.uniform(15.0, 70.0, size=n)
        angle = rng.uniform(0.0, 2 * np.pi, size=n)
        self._relief_k = (2 * np.pi / wavelength)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
        self._relief_phase = rng.uniform(0.0, 2 * np.pi, size=n)

    def height(self, xy: np.ndarray, *, with_class: bool = False):
        """Ground height at world points ``xy`` (P, 2) (and the surface class when asked)."""
        route, zones = self.route, self.zones
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        k = min(12, len(route.s))
        d, idx = route.tree.query(xy, k=k)
        d = d.reshape(len(xy), k)
        idx = idx.reshape(len(xy), k)
        w = np.exp(-(d**2 - d[:, :1] ** 2) / (2 * GROUND_SIGMA**2))
        z = np.sum(w * route.z[idx], axis=1) / np.sum(w, axis=1)
        near = idx[:, 0]
        dist = d[:, 0]
        # the road is offset to the left of the driven path (the ego drives in the right lane)
        left = np.einsum("ij,ij->i", xy - route.xy[near], route.normal[near]) > 0
        hw = zones.road_hw[near] + np.where(left, 1.0, -1.0) * zones.lane_shift[near]
        edge = hw + zones.sidewalk[near]
        ramp = np.clip((dist - edge - 3.0) / 15.0, 0.0, 1.0)
        waves = xy[:, :1] * self._relief_k[:, 0] + xy[:, 1:] * self._relief_k[:, 1] + self._relief_phase
        relief = np.sin(waves).sum(axis=1) / np.sqrt(len(self._relief_phase))
        z = z + ramp * zones.roughness[near] * relief
        # grass: per-vertex height noise on the ground grid, from 0.5 m behind the edge
        grass = np.clip((dist - edge - 0.5) / 1.0, 0.0, 1.0) * zones.verge_noise[near]
        z = z + grass * grid_noise(np.round(xy / self.cell).astype(np.int64), self.seed)
        if not with_class:
            return z
        cls = np.where(dist < hw, ROAD, np.where(dist < edge, SIDEWALK, TERRAIN))
        return z, cls
