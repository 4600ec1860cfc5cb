"""Moving vehicles: oncoming traffic in the lane ``oncoming_lane_offset`` left of the route.

Each vehicle meets the ego vehicle at a random point of the route (``moving_vehicle_rate``
per 100 m, over the driven stretch and ``max_range`` beyond both ends) and drives at a
constant 5-15 m/s against the direction of travel; at a given time the vehicles within
reach of the sensor are meshed into a small scene of their own.
"""

from __future__ import annotations

import numpy as np

from eliot_lo.sim.config import WorldConfig
from eliot_lo.sim.layout import PartTable, add_car
from eliot_lo.sim.meshing import mesh_parts
from eliot_lo.sim.route import Route
from eliot_lo.sim.surfaces import MOVING_CAR, MOVING_INSTANCE0
from eliot_lo.sim.templates import templates

__all__ = ["MovingVehicles"]


class MovingVehicles:
    """The oncoming vehicles along ``route``, driven at ``times`` (one per frame), seen out to
    ``max_range``; ``rng`` draws them."""

    def __init__(self, route: Route, times: np.ndarray, max_range: float, config: WorldConfig,
                 rng: np.random.Generator):
        self.route = route
        self.max_range = max_range
        self.config = config
        s_lo, s_hi = route.s_frames[0], route.s_frames[-1]
        span = max(s_hi - s_lo, 1.0) + 2 * max_range
        n = rng.poisson(config.moving_vehicle_rate * span / 100.0)
        self.meet_s = rng.uniform(s_lo - max_range, s_hi + max_range, n)
        t_meet = np.interp(self.meet_s, route.s_frames, times)
        # meeting points beyond the driven ends: extrapolate the clock at 10 m/s
        t_meet = np.where(self.meet_s < s_lo, times[0] - (s_lo - self.meet_s) / 10.0, t_meet)
        self.t_meet = np.where(self.meet_s > s_hi, times[-1] + (self.meet_s - s_hi) / 10.0, t_meet)
        self.speed = rng.uniform(5.0, 15.0, n)
        b = PartTable()
        for k in range(n):  # object k: group k, each car in its own frame at the origin
            add_car(b, rng, np.zeros(2), 0.0, MOVING_CAR, MOVING_INSTANCE0 + k)
        self.parts = b.arrays()
        self._templates = templates()

    def __len__(self) -> int:
        return len(self.speed)

    def at(self, time: float, position: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """The mesh (see :mod:`.meshing`) of the vehicles at ``time`` within reach of
        ``position`` (world xyz); None when there are none."""
        if len(self.speed) == 0:
            return None
        cfg = self.config
        s = self.meet_s - self.speed * (time - self.t_meet)  # oncoming: arc length decreases
        xy, z, t, n = self.route.at(s)
        pos = xy + cfg.oncoming_lane_offset * n
        dist = np.linalg.norm(pos - position[:2], axis=1)
        inside = (s > self.route.s[0]) & (s < self.route.s[-1])
        visible = inside & (dist < self.max_range + 10.0) & (dist > cfg.corridor_half_width)
        if not np.any(visible):
            return None
        parts = {k: a.copy() for k, a in self.parts.items()}
        g = parts["group"]
        sel_parts = np.flatnonzero(visible[g])
        yaw = np.arctan2(-t[:, 1], -t[:, 0])
        c, sn = np.cos(yaw[g]), np.sin(yaw[g])
        lx, ly = parts["x"], parts["y"]
        parts["x"] = pos[g, 0] + c * lx - sn * ly
        parts["y"] = pos[g, 1] + sn * lx + c * ly
        parts["yaw"] = parts["yaw"] + yaw[g]
        parts["z"] = z[g] + parts["dz"]
        return mesh_parts(sel_parts, parts, self._templates)
