"""A procedural street world built along a trajectory, meshed in tiles for ray casting.

:class:`StreetWorld` puts the pieces together, all deterministic from ``seed`` and the
trajectory:

1. **Layout** (:mod:`.layout`, pure numpy): the route (:mod:`.route`: the LiDAR positions
   resampled every metre of driven arc length, extended straight by ``max_range + 40 m``
   at both ends, on the ground ``mount_height`` below the sensor), the zones and the ground
   height field (:mod:`.ground`), and the table of object parts placed along the route and
   kept clear of the driven corridor.
2. **Meshing** (:mod:`.meshing`): ground and parts are meshed lazily per ``tile_size``
   square tile (cached) from unit templates (:mod:`.templates`).
3. **Scenes**: :meth:`StreetWorld.scene_at` assembles the tiles within reach of the sensor
   into one ray-casting scene (:mod:`.raycast`), centred on a point snapped to a
   ``rebuild_step`` grid (float32 coordinates stay small; a scan depends only on its own
   pose, not on the frames before).
4. **Moving vehicles** (:mod:`.vehicles`, optional): oncoming traffic, meshed per frame
   into a small second scene (:meth:`StreetWorld.vehicles_at`).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from eliot_lo.errors import EliotError
from eliot_lo.sim.config import SensorConfig, WorldConfig
from eliot_lo.sim.layout import Layout, world_rng
from eliot_lo.sim.meshing import MAX_OBJECT_REACH, TileMesher
from eliot_lo.sim.raycast import RayCaster, check_backend, make_raycaster, resolve_threads
from eliot_lo.sim.route import Route
from eliot_lo.sim.vehicles import MovingVehicles

__all__ = ["StreetWorld", "WindowScene"]


@dataclass
class WindowScene:
    """One ray-casting scene: tiles around ``anchor`` (world xy, subtracted from coordinates)."""

    caster: RayCaster
    anchor: np.ndarray  # (3,) world offset of the scene's coordinates
    albedo: np.ndarray  # (F,) float32 per triangle
    cls: np.ndarray  # (F,) uint8 per triangle
    loss: np.ndarray  # (F,) float32 probability that a return from the triangle is lost
    inst: np.ndarray  # (F,) uint16 instance id (cars; 0 for everything else)


class StreetWorld:
    """The world along one trajectory (see the module docstring).

    ``StreetWorld(T_world_lidar, times, sensor, world, seed)``; then :meth:`scene_at` for the
    static scene around a pose and :meth:`vehicles_at` for the moving vehicles at a time.
    ``layout`` holds the route, zones, ground and part table; ``tiles`` their meshes.
    """

    def __init__(
        self,
        T_world_lidar: np.ndarray,
        times: np.ndarray | None = None,
        sensor: SensorConfig | None = None,
        world: WorldConfig | None = None,
        seed: int = 0,
        *,
        backend: str = "embree",
        threads: int | None = None,
        tile_cache: int = 192,
    ):
        T = np.asarray(T_world_lidar, dtype=np.float64)
        if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
            raise EliotError(f"T_world_lidar must have shape (N, 4, 4), got {T.shape}")
        if not np.all(np.isfinite(T)):
            raise EliotError("T_world_lidar has non-finite values")
        self.sensor = sensor if sensor is not None else SensorConfig()
        self.config = world if world is not None else WorldConfig()
        self.seed = int(seed)
        self.backend = backend
        check_backend(backend)  # fail before any work
        self.threads = resolve_threads(threads)  # ray casting
        self.times = (np.arange(len(T)) / self.sensor.rate_hz if times is None
                      else np.asarray(times, dtype=np.float64))
        self.layout = Layout.build(T, self.times, self.sensor, self.config, self.seed)
        self.tiles = TileMesher(self.layout, self.config, self.seed, cache=tile_cache)
        self._scenes: OrderedDict[tuple[int, int], WindowScene] = OrderedDict()
        self.vehicles = (MovingVehicles(self.route, self.times, self.sensor.max_range, self.config,
                                        world_rng(self.seed, 30))
                         if self.config.moving_vehicles else None)

    @property
    def route(self) -> Route:
        return self.layout.route

    @property
    def parts(self) -> dict[str, np.ndarray]:
        """The part table (see :class:`~eliot_lo.sim.layout.Layout`)."""
        return self.layout.parts

    @property
    def num_objects(self) -> int:
        return self.layout.num_objects

    @property
    def zone_names(self) -> list[str]:
        return self.layout.zones.names

    @property
    def zone_bounds(self) -> np.ndarray:
        return self.layout.zones.bounds

    def ground_height(self, xy: np.ndarray, *, with_class: bool = False):
        """Ground height at world points ``xy`` (P, 2) (and the surface class when asked)."""
        return self.layout.ground.height(xy, with_class=with_class)

    def tile(self, i: int, j: int):
        """Triangles (world frame), albedo, class, loss and instance of tile ``(i, j)`` (cached)."""
        return self.tiles.tile(i, j)

    def window_radius(self) -> float:
        return self.sensor.max_range + self.config.rebuild_step * np.sqrt(0.5) + MAX_OBJECT_REACH

    def scene_at(self, position: np.ndarray) -> WindowScene:
        """The static scene covering everything within ``max_range`` of ``position`` (world xyz)."""
        step = self.config.rebuild_step
        key = (int(np.floor(position[0] / step + 0.5)), int(np.floor(position[1] / step + 0.5)))
        if key in self._scenes:
            self._scenes.move_to_end(key)
            return self._scenes[key]
        anchor_xy = np.array(key, dtype=np.float64) * step
        radius = self.window_radius()
        ts = self.config.tile_size
        i0, i1 = int(np.floor((anchor_xy[0] - radius) / ts)), int(np.floor((anchor_xy[0] + radius) / ts))
        j0, j1 = int(np.floor((anchor_xy[1] - radius) / ts)), int(np.floor((anchor_xy[1] + radius) / ts))
        meshes = []
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                # distance from the anchor to the tile square
                dx = max(i * ts - anchor_xy[0], 0.0, anchor_xy[0] - (i + 1) * ts)
                dy = max(j * ts - anchor_xy[1], 0.0, anchor_xy[1] - (j + 1) * ts)
                if dx * dx + dy * dy <= radius * radius:
                    meshes.append(self.tile(i, j))
        tris = np.concatenate([m[0] for m in meshes])
        anchor = np.array([anchor_xy[0], anchor_xy[1], float(np.round(self.route.z.mean()))])
        scene = WindowScene(
            caster=make_raycaster((tris - anchor).astype(np.float32), self.backend, self.threads),
            anchor=anchor,
            albedo=np.concatenate([m[1] for m in meshes]),
            cls=np.concatenate([m[2] for m in meshes]),
            loss=np.concatenate([m[3] for m in meshes]),
            inst=np.concatenate([m[4] for m in meshes]),
        )
        self._scenes[key] = scene
        if len(self._scenes) > 2:
            self._scenes.popitem(last=False)
        return scene

    def vehicles_at(self, time: float, position: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """Triangles (world frame), albedo, class, loss and instance of the moving vehicles at ``time``
        within reach of ``position``; None when there are none."""
        return None if self.vehicles is None else self.vehicles.at(time, position)
