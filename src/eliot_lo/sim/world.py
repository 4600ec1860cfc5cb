"""A procedural street world built along a trajectory, meshed in tiles for ray casting.

Construction (all deterministic from ``seed`` and the trajectory):

1. **Route.** The LiDAR positions are resampled every ``ROUTE_STEP`` metres of driven arc
   length and extended straight by ``max_range + 40 m`` before the first and after the last
   pose (so the sensor sees a road ahead and behind). The ground height of the route is the
   point ``mount_height`` below the sensor, ``T_world_lidar @ (0, 0, -h)``.
2. **Zones.** The route is cut into zones (``WorldConfig.zone_length``) whose kind (urban,
   residential, open road as in KITTI 01) is drawn from ``zone_weights``; each kind's
   :class:`~eliot_lo.sim.config.ZoneConfig` sets the road (its half width, and how far its
   centre lies left of the driven path: the ego drives in the right lane), the sidewalk and
   kerb, and how many buildings, plot boundaries, trees, bushes, poles, signs, furniture and
   parked cars stand per 100 m and side.
3. **Objects** are instances of unit templates (boxes, prisms, jittered icospheres for
   bushes, extruded irregular hedge pieces, clouds of scattered leaf clumps for tree crowns,
   slatted fence panels) placed relative to the route's local frame (tangent, left normal),
   in layers with their own random streams: the kerb and sidewalk slabs; the frontage
   (buildings, plots fronted by hedges, fences or low walls, guard rails on open roads);
   street furniture (poles, lamps, signs, bins, benches, cabinets, bollards); vegetation
   (street and garden trees, bushes, low kerb-side hedges, far trees, tree belts); parked
   cars (rows at the kerb on both sides, driveways), each car with its own instance id.
   Every part of every object is checked against the whole route with a k-d tree: an
   object with any footprint point closer than ``corridor_half_width`` to the route is
   dropped, so nothing stands in the driven corridor, also where the route crosses itself
   or turns.
4. **Ground**: a height field on a global ``ground_cell`` grid; the height at a point is a
   Gaussian-weighted mean (sigma 3 m) of the route's ground heights nearest to it, plus a
   smooth sum-of-sines relief off the road (zero within 3 m of the road edge, growing to
   the zone's ``terrain_roughness``), plus grass: per-vertex height noise (``verge_noise``)
   from a hash of the grid vertex, so neighbouring tiles agree. Triangles are labelled
   road, sidewalk or terrain.
5. **Tiles.** Ground and objects are meshed lazily per ``tile_size`` square tile (cached).
   :meth:`StreetWorld.scene_at` assembles the tiles within reach of the sensor into one
   ray-casting scene, centred on a point snapped to a ``rebuild_step`` grid (float32
   coordinates stay small; a scan depends only on its own pose, not on the frames before).

Moving vehicles (optional) drive in the oncoming lane (``oncoming_lane_offset`` to the left
of the route); each meets the ego vehicle at a random point of the route. They are meshed
per frame into a small second scene.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from eliot_lo.errors import EliotError
from eliot_lo.sim.config import SensorConfig, WorldConfig, ZoneConfig
from eliot_lo.sim.raycast import RayCaster, check_backend, make_raycaster

__all__ = ["SURFACE_CLASSES", "Route", "StreetWorld", "WindowScene"]

ROUTE_STEP = 1.0  # m between route samples
GROUND_SIGMA = 3.0  # m, smoothing of the route height into the ground
MAX_OBJECT_REACH = 25.0  # m, the largest distance of a triangle from its instance anchor
# windows: a return from a facade is lost with this probability (glass passes or mirrors
# the beam away); car cabins lose half of theirs
GLASS_LOSS = (0.1, 0.3)

# surface class -> (name, albedo low, albedo high): KITTI-like reflectance in [0, 1]
SURFACE_CLASSES: dict[int, tuple[str, float, float]] = {
    1: ("road", 0.12, 0.22),
    2: ("sidewalk", 0.22, 0.32),
    3: ("terrain", 0.25, 0.40),
    4: ("building", 0.15, 0.55),
    5: ("wall", 0.25, 0.50),
    6: ("fence", 0.30, 0.60),
    7: ("pole", 0.30, 0.55),
    8: ("sign", 0.85, 0.98),
    9: ("trunk", 0.20, 0.32),
    10: ("vegetation", 0.30, 0.50),
    11: ("car", 0.05, 0.80),
    12: ("moving_car", 0.05, 0.80),
    13: ("other_object", 0.15, 0.60),
}
(ROAD, SIDEWALK, TERRAIN, BUILDING, WALL, FENCE, POLE, SIGN, TRUNK, VEGETATION, CAR, MOVING_CAR,
 OTHER_OBJECT) = range(1, 14)
GROUND_CLASSES = (ROAD, SIDEWALK, TERRAIN)

# surface class -> SemanticKITTI label id (config/semantic-kitti.yaml); walls are "fence"
# there (it has no wall class), a moving car is "moving-car"
SEMANTIC_KITTI_IDS: dict[int, int] = {
    ROAD: 40, SIDEWALK: 48, TERRAIN: 72, BUILDING: 50, WALL: 51, FENCE: 51, POLE: 80, SIGN: 81,
    TRUNK: 71, VEGETATION: 70, CAR: 10, MOVING_CAR: 252, OTHER_OBJECT: 99,
}
MOVING_INSTANCE0 = 0x8000  # instance ids of moving vehicles start here (parked cars below)


# --------------------------------------------------------------------------- templates


def _box_template() -> tuple[np.ndarray, np.ndarray]:
    """Unit box: x, y in [-0.5, 0.5], z in [0, 1] (the bottom face is kept for overhangs)."""
    v = np.array(
        [[x, y, z] for z in (0.0, 1.0) for y in (-0.5, 0.5) for x in (-0.5, 0.5)], dtype=np.float64
    )
    f = np.array(
        [
            [0, 2, 1], [1, 2, 3],  # bottom
            [4, 5, 6], [5, 7, 6],  # top
            [0, 1, 4], [1, 5, 4],  # y = -0.5
            [2, 6, 3], [3, 6, 7],  # y = +0.5
            [0, 4, 2], [2, 4, 6],  # x = -0.5
            [1, 3, 5], [3, 7, 5],  # x = +0.5
        ]
    )
    return v, f


def _prism_template(sides: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Unit cylinder approximated by a ``sides``-gon prism, radius 1, z in [0, 1], top cap."""
    a = 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    v = np.concatenate([np.c_[ring, np.zeros(sides)], np.c_[ring, np.ones(sides)], [[0, 0, 1.0]]])
    i = np.arange(sides)
    j = (i + 1) % sides
    side = np.concatenate([np.stack([i, j, i + sides], 1), np.stack([j, j + sides, i + sides], 1)])
    cap = np.stack([i + sides, j + sides, np.full(sides, 2 * sides)], 1)
    return v, np.concatenate([side, cap])


@lru_cache(maxsize=1)
def _sphere_templates(variants: int = 6) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Icospheres (80 faces) with fixed radial jitter, ``variants`` shapes for tree crowns."""
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    v0 = np.asarray(ico.vertices, dtype=np.float64)
    f = np.asarray(ico.faces)
    rng = np.random.default_rng(0xC0)
    out = []
    for _ in range(variants):
        scale = 1.0 + rng.uniform(-0.22, 0.22, size=(len(v0), 1))
        out.append((v0 * scale, f))
    return tuple(out)


@lru_cache(maxsize=1)
def _leaf_templates(variants: int = 4, leaves: int = 240) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Tree crowns as clouds of scattered leaf clumps: ``leaves`` small triangles (circumradius
    0.1-0.19 of the crown radius, random orientation) in the unit ball, denser towards its
    surface.

    About 40 % of the rays aimed at a crown pass it (10-20 % through its middle) and hit what
    stands behind it, as through a real tree.
    """
    rng = np.random.default_rng(0x1EAF)
    out = []
    for _ in range(variants):
        d = rng.normal(size=(leaves, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        centre = d * (0.82 * rng.random((leaves, 1)) ** 0.3)  # leaf tips stay inside the unit ball
        nrm = rng.normal(size=(leaves, 3))
        a = np.cross(nrm, rng.normal(size=(leaves, 3)))
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b = np.cross(nrm / np.linalg.norm(nrm, axis=1, keepdims=True), a)
        size = rng.uniform(0.1, 0.185, size=(leaves, 1))
        v = np.stack([centre + size * a,
                      centre + size * (-0.5 * a + 0.866 * b),
                      centre + size * (-0.5 * a - 0.866 * b)], axis=1).reshape(-1, 3)
        out.append((v, np.arange(3 * leaves).reshape(-1, 3)))
    return tuple(out)


@lru_cache(maxsize=1)
def _hedge_templates(variants: int = 4, stations: int = 9) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Irregular hedge pieces: a rounded cross-section (x in [-0.5, 0.5], y in [-0.5, 0.5],
    z in [0, ~1.05]) extruded along x through ``stations`` stations, every vertex pushed in or
    out along the section's normal by a fixed random amount, ends closed."""
    section = np.array([[-0.5, 0.0], [-0.52, 0.35], [-0.5, 0.7], [-0.38, 0.95], [0.0, 1.05],
                        [0.38, 0.95], [0.5, 0.7], [0.52, 0.35], [0.5, 0.0]])
    outward = section - np.array([0.0, 0.4])
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    k = len(section)
    rng = np.random.default_rng(0x4ED6E)
    out = []
    for _ in range(variants):
        x = np.linspace(-0.5, 0.5, stations)
        push = rng.normal(0.0, 0.07, size=(stations, k, 1)).clip(-0.15, 0.15)
        push[:, [0, -1]] *= 0.5  # the foot stays near the ground line
        yz = section[None] + push * outward[None]
        xs = np.broadcast_to(x[:, None], (stations, k)) + rng.uniform(-0.02, 0.02, (stations, k))
        xs[[0, -1]] = x[[0, -1], None]
        v = np.concatenate([np.stack([xs, yz[..., 0], yz[..., 1]], -1).reshape(-1, 3),
                            [[-0.5, 0.0, 0.5], [0.5, 0.0, 0.5]]])
        f = []
        for i in range(stations - 1):
            for j in range(k - 1):
                a, b, c, d = i * k + j, i * k + j + 1, (i + 1) * k + j, (i + 1) * k + j + 1
                f += [[a, c, b], [b, c, d]]
        c0, c1 = len(v) - 2, len(v) - 1
        last = (stations - 1) * k
        f += [[c0, j + 1, j] for j in range(k - 1)] + [[c1, last + j, last + j + 1] for j in range(k - 1)]
        out.append((v, np.asarray(f)))
    return tuple(out)


def _slat_template(slats: int = 12, cover: float = 0.55) -> tuple[np.ndarray, np.ndarray]:
    """A slatted fence panel: ``slats`` vertical quads (width ``cover`` of their pitch) and two
    rails in the plane y = 0, x in [-0.5, 0.5], z in [0, 1]; rays pass between the slats."""
    quads = []
    pitch = 1.0 / slats
    for k in range(slats):
        x0 = -0.5 + k * pitch + 0.5 * (1 - cover) * pitch
        quads.append((x0, x0 + cover * pitch, 0.0, 1.0))
    for z in (0.15, 0.8):
        quads.append((-0.5, 0.5, z, z + 0.06))
    v, f = [], []
    for x0, x1, z0, z1 in quads:
        i = len(v)
        v += [[x0, 0.0, z0], [x1, 0.0, z0], [x0, 0.0, z1], [x1, 0.0, z1]]
        f += [[i, i + 1, i + 2], [i + 1, i + 3, i + 2]]
    return np.asarray(v, dtype=np.float64), np.asarray(f)


def _templates() -> list[tuple[np.ndarray, np.ndarray]]:
    return [_box_template(), _prism_template(), *_sphere_templates(), *_leaf_templates(),
            *_hedge_templates(), _slat_template()]


NUM_SPHERE_VARIANTS = 6
NUM_LEAF_VARIANTS = 4
NUM_HEDGE_VARIANTS = 4
TPL_BOX, TPL_PRISM, TPL_SPHERE0 = 0, 1, 2
TPL_LEAVES0 = TPL_SPHERE0 + NUM_SPHERE_VARIANTS
TPL_HEDGE0 = TPL_LEAVES0 + NUM_LEAF_VARIANTS
TPL_SLATS = TPL_HEDGE0 + NUM_HEDGE_VARIANTS
# footprint of each template in the ground plane: "box" (|x|, |y| <= 0.5, outline sampled) or
# the radius around the centre in units of max(sx, sy) (the jittered spheres reach 1.22)
_TPL_RADIUS = {TPL_PRISM: 1.0, **{TPL_SPHERE0 + k: 1.25 for k in range(NUM_SPHERE_VARIANTS)},
               **{TPL_LEAVES0 + k: 1.05 for k in range(NUM_LEAF_VARIANTS)}}
_BOX_LIKE = (TPL_BOX, TPL_SLATS, *range(TPL_HEDGE0, TPL_HEDGE0 + NUM_HEDGE_VARIANTS))


# --------------------------------------------------------------------------- route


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

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, ground height, tangent and normal at arc lengths ``s`` (interpolated)."""
        s = np.clip(np.asarray(s, dtype=np.float64), self.s[0], self.s[-1])
        xy = np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])], -1)
        z = np.interp(s, self.s, self.z)
        t = np.stack([np.interp(s, self.s, self.tangent[:, 0]), np.interp(s, self.s, self.tangent[:, 1])], -1)
        t /= np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-12)
        n = np.stack([-t[..., 1], t[..., 0]], axis=-1)
        return xy, z, t, n


# --------------------------------------------------------------------------- instances


class _Builder:
    """Collects object parts (template instances) grouped into objects."""

    def __init__(self) -> None:
        self.cols: dict[str, list] = {k: [] for k in (
            "tpl", "sx", "sy", "sz", "yaw", "x", "y", "dz", "albedo", "loss", "cls", "group",
            "anchor_x", "anchor_y", "inst",
        )}
        self.group = 0

    def part(self, tpl, size, yaw, xy, dz, albedo, cls, anchor, loss: float = 0.0, inst: int = 0) -> None:
        c = self.cols
        c["inst"].append(inst)
        c["tpl"].append(tpl)
        c["sx"].append(size[0])
        c["sy"].append(size[1])
        c["sz"].append(size[2])
        c["yaw"].append(yaw)
        c["x"].append(xy[0])
        c["y"].append(xy[1])
        c["dz"].append(dz)
        c["albedo"].append(albedo)
        c["loss"].append(loss)
        c["cls"].append(cls)
        c["group"].append(self.group)
        c["anchor_x"].append(anchor[0])
        c["anchor_y"].append(anchor[1])

    def next_object(self) -> None:
        self.group += 1

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=np.int64 if k in ("tpl", "cls", "group", "inst") else np.float64)
                for k, v in self.cols.items()}


def _footprint(parts: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground-plane sample points of every part: ``(points (P, 2), margin (P,), part (P,))``.

    Boxes and fence panels: their outline every <= 1 m (margin 0); prisms, spheres and
    crowns: the centre with their radius as margin.
    """
    pts, margin, owner = [], [], []
    box = np.flatnonzero(np.isin(parts["tpl"], _BOX_LIKE))
    if len(box):
        for idx_chunk in np.array_split(box, max(1, len(box) // 4096)):
            lx = parts["sx"][idx_chunk]
            ly = parts["sy"][idx_chunk]
            n_seg = int(np.clip(np.ceil(max(lx.max(initial=1), ly.max(initial=1))), 8, 64))
            u = np.linspace(-0.5, 0.5, n_seg + 1)
            outline = np.concatenate([
                np.stack([u, np.full_like(u, -0.5)], 1), np.stack([u, np.full_like(u, 0.5)], 1),
                np.stack([np.full_like(u, -0.5), u], 1), np.stack([np.full_like(u, 0.5), u], 1),
            ])
            local = outline[None] * np.stack([lx, ly], 1)[:, None, :]
            c, s = np.cos(parts["yaw"][idx_chunk]), np.sin(parts["yaw"][idx_chunk])
            wx = c[:, None] * local[..., 0] - s[:, None] * local[..., 1] + parts["x"][idx_chunk, None]
            wy = s[:, None] * local[..., 0] + c[:, None] * local[..., 1] + parts["y"][idx_chunk, None]
            pts.append(np.stack([wx, wy], -1).reshape(-1, 2))
            margin.append(np.zeros(wx.size))
            owner.append(np.repeat(idx_chunk, outline.shape[0]))
    round_ = np.flatnonzero(~np.isin(parts["tpl"], _BOX_LIKE))
    if len(round_):
        radius = np.array([_TPL_RADIUS[int(t)] for t in parts["tpl"][round_]])
        pts.append(np.stack([parts["x"][round_], parts["y"][round_]], 1))
        margin.append(radius * np.maximum(parts["sx"][round_], parts["sy"][round_]))
        owner.append(round_)
    if not pts:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64)
    return np.concatenate(pts), np.concatenate(margin), np.concatenate(owner)


def _grid_noise(ij: np.ndarray, seed: int) -> np.ndarray:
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


# --------------------------------------------------------------------------- world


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
        self.times = (np.arange(len(T)) / self.sensor.rate_hz if times is None
                      else np.asarray(times, dtype=np.float64))
        self.route = Route.from_trajectory(T, self.sensor.mount_height, self.sensor.max_range + 40.0)
        self._tree = cKDTree(self.route.xy)
        self._make_zones()
        self._make_relief()
        self._templates = _templates()
        self._make_objects()
        # tile -> (triangles (F, 3, 3) world frame, albedo, class, loss), least recently used first
        self._tiles: OrderedDict[tuple[int, int], tuple[np.ndarray, ...]] = OrderedDict()
        self._tile_cache = tile_cache
        self._scenes: OrderedDict[tuple[int, int], WindowScene] = OrderedDict()
        self._make_vehicles()

    # ------------------------------------------------------------------ layout

    def _rng(self, *keys: int) -> np.random.Generator:
        # zigzag-encode so negative keys (tile indices) are valid seed words
        words = [2 * k if k >= 0 else -2 * k - 1 for k in keys]
        return np.random.default_rng([self.seed, 0x5717, *words])

    def _make_zones(self) -> None:
        rng = self._rng(1)
        cfg = self.config
        kinds = list(cfg.zone_weights)
        p = np.array([cfg.zone_weights[k] for k in kinds], dtype=np.float64)
        p /= p.sum()
        bounds, names = [0.0], []
        total = self.route.s[-1]
        s_f = self.route.s_frames
        if len(s_f) > 1:
            dt = np.maximum(np.diff(self.times), 1e-3)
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
        self.zone_bounds = np.asarray(bounds)
        self.zone_names = names
        self.zone_road_hw = np.array([rng.uniform(*cfg.zones[k].road_half_width) for k in names])
        zone_of_sample = np.clip(np.searchsorted(self.zone_bounds, self.route.s, side="right") - 1,
                                 0, len(names) - 1)
        self.zone_sidewalk = np.array([rng.uniform(*cfg.zones[k].sidewalk_width) for k in names])

        def blend(per_zone: np.ndarray) -> np.ndarray:
            """Per route sample, blended across zone borders over ~20 m."""
            v = per_zone[zone_of_sample]
            padded = np.concatenate([np.full(10, v[0]), v, np.full(10, v[-1])])
            return np.convolve(padded, np.ones(21) / 21.0, mode="valid")

        self.road_hw = blend(self.zone_road_hw)
        self.lane_shift = blend(np.array([cfg.zones[k].lane_shift for k in names]))
        self.sidewalk = blend(self.zone_sidewalk)
        self.zone_of_sample = zone_of_sample
        self.roughness = np.array([cfg.zones[k].terrain_roughness for k in names])[zone_of_sample]
        self.verge_noise = np.array([cfg.zones[k].verge_noise for k in names])[zone_of_sample]

    def _make_relief(self) -> None:
        rng = self._rng(2)
        n = 6
        wavelength = rng.uniform(15.0, 70.0, size=n)
        angle = rng.uniform(0.0, 2 * np.pi, size=n)
        self._relief_k = (2 * np.pi / wavelength)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
        self._relief_phase = rng.uniform(0.0, 2 * np.pi, size=n)

    def ground_height(self, xy: np.ndarray, *, with_class: bool = False):
        """Ground height at world points ``xy`` (P, 2) (and the surface class when asked)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        k = min(12, len(self.route.s))
        d, idx = self._tree.query(xy, k=k)
        d = d.reshape(len(xy), k)
        idx = idx.reshape(len(xy), k)
        w = np.exp(-(d**2 - d[:, :1] ** 2) / (2 * GROUND_SIGMA**2))
        z = np.sum(w * self.route.z[idx], axis=1) / np.sum(w, axis=1)
        near = idx[:, 0]
        dist = d[:, 0]
        # the road is offset to the left of the driven path (the ego drives in the right lane)
        left = np.einsum("ij,ij->i", xy - self.route.xy[near], self.route.normal[near]) > 0
        hw = self.road_hw[near] + np.where(left, 1.0, -1.0) * self.lane_shift[near]
        edge = hw + self.sidewalk[near]
        ramp = np.clip((dist - edge - 3.0) / 15.0, 0.0, 1.0)
        waves = xy[:, :1] * self._relief_k[:, 0] + xy[:, 1:] * self._relief_k[:, 1] + self._relief_phase
        relief = np.sin(waves).sum(axis=1) / np.sqrt(len(self._relief_phase))
        z = z + ramp * self.roughness[near] * relief
        # grass: per-vertex height noise on the ground grid, from 0.5 m behind the edge
        cell = self.config.ground_cell
        grass = np.clip((dist - edge - 0.5) / 1.0, 0.0, 1.0) * self.verge_noise[near]
        z = z + grass * _grid_noise(np.round(xy / cell).astype(np.int64), self.seed)
        if not with_class:
            return z
        cls = np.where(dist < hw, ROAD, np.where(dist < edge, SIDEWALK, TERRAIN))
        return z, cls

    def _make_objects(self) -> None:
        b = _Builder()
        route = self.route
        self._next_instance = 1
        for zi, name in enumerate(self.zone_names):
            zone = self.config.zones[name]
            s0, s1 = self.zone_bounds[zi], min(self.zone_bounds[zi + 1], route.s[-1])
            if s1 <= s0:
                continue
            for side_i, side in enumerate((-1.0, 1.0)):  # right, left
                # one random stream per layer, so that retuning one layer keeps the others
                self._kerb(b, self._rng(10, zi, side_i), zone, s0, s1, side)
                self._frontage(b, self._rng(11, zi, side_i), zone, s0, s1, side)
                self._street_furniture(b, self._rng(12, zi, side_i), zone, s0, s1, side)
                self._vegetation(b, self._rng(13, zi, side_i), zone, s0, s1, side)
                self._parked_cars(b, self._rng(14, zi, side_i), zone, s0, s1, side)
        parts = b.arrays()
        keep = self._clear_of_corridor(parts)
        parts = {k: v[keep] for k, v in parts.items()}
        # base heights from the ground at each object's anchor
        anchor = np.stack([parts["anchor_x"], parts["anchor_y"]], 1)
        z0 = self.ground_height(anchor) if len(anchor) else np.zeros(0)
        parts["z"] = z0 + parts["dz"]
        ts = self.config.tile_size
        parts["tile_i"] = np.floor(parts["x"] / ts).astype(np.int64)
        parts["tile_j"] = np.floor(parts["y"] / ts).astype(np.int64)
        self.parts = parts
        self._tile_index: dict[tuple[int, int], np.ndarray] = {}
        if len(parts["x"]):
            key = parts["tile_i"] * 1_000_003 + parts["tile_j"]
            order = np.argsort(key, kind="stable")
            uniq, start = np.unique(key[order], return_index=True)
            ends = np.append(start[1:], len(order))
            for a, e in zip(start, ends):
                i0 = order[a]
                self._tile_index[(int(parts["tile_i"][i0]), int(parts["tile_j"][i0]))] = order[a:e]
        self.num_objects = int(len(np.unique(parts["group"]))) if len(parts["group"]) else 0

    def _clear_of_corridor(self, parts: dict[str, np.ndarray]) -> np.ndarray:
        """Parts whose whole object keeps ``corridor_half_width`` from every route sample."""
        n = len(parts["tpl"])
        if n == 0:
            return np.zeros(0, dtype=bool)
        pts, margin, owner = _footprint(parts)
        d, _ = self._tree.query(pts, k=1)
        bad_part = np.zeros(n, dtype=bool)
        np.logical_or.at(bad_part, owner, d - margin < self.config.corridor_half_width)
        bad_group = np.zeros(parts["group"].max() + 1, dtype=bool)
        bad_group[parts["group"][bad_part]] = True
        return ~bad_group[parts["group"]]

    def _frame(self, s: float, side: float):
        """Route point, tangent, left normal, the road's half width on ``side`` (-1 right,
        +1 left) and the heading at arc length ``s``."""
        xy, z, t, n = self.route.at(np.array([s]))
        hw = float(np.interp(s, self.route.s, self.road_hw) + side * np.interp(s, self.route.s, self.lane_shift))
        return xy[0], t[0], n[0], hw, float(np.arctan2(t[0, 1], t[0, 0]))

    def _edge(self, s: float, side: float) -> float:
        """Lateral distance of the back of the sidewalk on ``side`` (the road edge where there is
        none)."""
        return self._frame(s, side)[3] + float(np.interp(s, self.route.s, self.sidewalk))

    def _albedo(self, rng, cls: int) -> float:
        _, lo, hi = SURFACE_CLASSES[cls]
        return float(rng.uniform(lo, hi))

    def _along(self, s0: float, s1: float, piece: float):
        """``(a, e, mid)`` pieces of at most ``piece`` metres covering ``[s0, s1]``."""
        n = max(1, int(np.ceil((s1 - s0) / piece)))
        for k in range(n):
            a, e = s0 + k * piece, min(s0 + (k + 1) * piece, s1)
            if e - a >= 0.3:
                yield a, e, 0.5 * (a + e)

    def _kerb(self, b: _Builder, rng, zone: ZoneConfig, s0: float, s1: float, side: float) -> None:
        """The raised sidewalk: slabs ``kerb_height`` above the road, 3 m long, whose road-side
        face is the kerb."""
        if zone.kerb_height <= 0:
            return
        albedo = self._albedo(rng, SIDEWALK)
        for a, e, mid in self._along(s0, s1, 3.0):
            xy, t, n, hw, yaw = self._frame(mid, side)
            sw = self._edge(mid, side) - hw
            if sw < 0.5:
                continue
            c = xy + side * (hw + 0.5 * sw) * n
            b.part(TPL_BOX, (e - a + 0.05, sw, zone.kerb_height + 0.25), yaw, c, -0.25,
                   albedo * rng.uniform(0.95, 1.05), SIDEWALK, c)
            b.next_object()

    def _boundary_kind(self, rng, zone: ZoneConfig) -> str | None:
        u = rng.random()
        for kind, p in (("hedge", zone.hedge_prob), ("fence", zone.fence_prob), ("wall", zone.front_wall_prob)):
            if u < p:
                return kind
            u -= p
        return None

    def _frontage(self, b: _Builder, rng, zone: ZoneConfig, s0: float, s1: float, side: float) -> None:
        """Plots along the road: buildings with gaps; plots fronted by hedges, fences or low
        walls at the back of the sidewalk; on open roads guard rails along the verge."""
        s = s0 + rng.uniform(0.0, 5.0)
        built_prev = False
        open_road = zone.building_prob < 0.1
        while s < s1:
            built = rng.random() < zone.building_prob
            if built:
                length = rng.uniform(*zone.building_length)
                if built_prev:
                    s += rng.uniform(0.3, 3.0)
                depth = rng.uniform(*zone.building_depth)
                height = rng.uniform(*zone.building_height)
                setback = rng.uniform(*zone.building_setback)
                mid = s + 0.5 * length
                xy, t, n, hw, yaw = self._frame(mid, side)
                c = xy + side * (self._edge(mid, side) + setback + 0.5 * depth) * n
                b.part(TPL_BOX, (length, depth, height + 1.0), yaw, c, -1.0,
                       self._albedo(rng, BUILDING), BUILDING, c, loss=rng.uniform(*GLASS_LOSS))
                b.next_object()
            else:
                length = rng.uniform(*zone.gap_length)
                setback = 10.0
                if open_road and rng.random() < zone.wall_prob:
                    self._barrier(b, rng, s, min(s + length, s1), side, "guardrail",
                                  lateral=rng.uniform(0.3, 1.0), from_edge=False)
            e = min(s + length, s1)
            kind = self._boundary_kind(rng, zone) if setback > 1.5 else None
            if kind is None and not built and not open_road and rng.random() < zone.wall_prob:
                kind = "wall" if rng.random() < 0.5 else "fence"
            if kind is not None:
                lateral = rng.uniform(2.0, 8.0) if open_road else rng.uniform(0.1, 0.5)
                gate = rng.uniform(1.0, 3.0) if built and rng.random() < 0.6 else 0.0
                self._barrier(b, rng, s, e - gate, side, kind, lateral=lateral)
            s += length
            built_prev = built

    def _barrier(self, b: _Builder, rng, s0: float, s1: float, side: float, kind: str, *,
                 lateral: float, from_edge: bool = True, height: float | None = None,
                 width: float | None = None) -> None:
        """A hedge, fence (slatted or solid panels), wall or guard rail along ``[s0, s1]``,
        ``lateral`` metres behind the sidewalk (``from_edge``) or the road edge, in pieces that
        follow the road."""
        h_default = {"wall": rng.uniform(0.6, 2.2), "fence": rng.uniform(1.0, 2.0),
                     "guardrail": 0.8, "hedge": rng.uniform(0.8, 2.5)}[kind]
        height = h_default if height is None else height
        cls = {"wall": WALL, "hedge": VEGETATION}.get(kind, FENCE)
        albedo = self._albedo(rng, cls)
        slatted = kind == "fence" and rng.random() < 0.6
        w_default = rng.uniform(0.6, 1.4)
        width = w_default if width is None else width
        for a, e, mid in self._along(s0, s1, 5.0):
            xy, t, n, hw, yaw = self._frame(mid, side)
            base = self._edge(mid, side) if from_edge else hw
            L = e - a + 0.05
            c = xy + side * (base + lateral) * n
            if kind == "hedge":  # an irregular piece (bumpy sides and top), slightly overlapping
                c = c + side * 0.5 * width * n
                b.part(TPL_HEDGE0 + int(rng.integers(NUM_HEDGE_VARIANTS)),
                       (L + 0.3, width * rng.uniform(0.9, 1.1), height * rng.uniform(0.9, 1.1)),
                       yaw + (np.pi if rng.random() < 0.5 else 0.0), c, -0.05,
                       albedo * rng.uniform(0.9, 1.1), VEGETATION, c)
                b.next_object()
                continue
            if kind == "wall":
                b.part(TPL_BOX, (L, 0.25, height + 0.3), yaw, c, -0.3, albedo, WALL, c)
            elif kind == "fence" and not slatted:  # solid panels
                b.part(TPL_BOX, (L, 0.05, height + 0.1), yaw, c, -0.1, albedo, FENCE, c)
            elif kind == "fence":  # slatted panels between posts, 2.5 m apart
                n_panel = max(1, int(round(L / 2.5)))
                for k in range(n_panel):
                    p = c + ((k + 0.5) / n_panel - 0.5) * L * t
                    b.part(TPL_SLATS, (L / n_panel, 0.05, height), yaw, p, 0.0, albedo, FENCE, c)
                    b.part(TPL_BOX, (0.08, 0.08, height + 0.2), yaw, p - 0.5 * L / n_panel * t,
                           -0.2, albedo, FENCE, c)
            else:  # guard rail: a rail on posts
                b.part(TPL_BOX, (L, 0.05, 0.3), yaw, c, 0.45, albedo, FENCE, c)
                for u in np.arange(-0.5 * L, 0.5 * L, 4.0):
                    b.part(TPL_BOX, (0.08, 0.08, 1.0), yaw, c + (u + 0.1) * t, -0.2, albedo, FENCE, c)
            b.next_object()

    def _street_furniture(
        self, b: _Builder, rng, zone: ZoneConfig, s0: float, s1: float, side: float
    ) -> None:
        """Poles (some with a lamp arm), signs, and other objects: bins, benches, cabinets,
        bollards."""
        length = s1 - s0
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.poles * length / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            c = xy + side * (hw + rng.uniform(0.3, 1.0)) * n
            r, h = rng.uniform(0.08, 0.15), rng.uniform(5.0, 9.0)
            al = self._albedo(rng, POLE)
            b.part(TPL_PRISM, (r, r, h + 0.2), 0.0, c, -0.2, al, POLE, c)
            if rng.random() < 0.5:  # lamp arm reaching over the sidewalk towards the road
                arm = rng.uniform(1.0, 2.0)
                b.part(TPL_BOX, (0.12, arm, 0.12), yaw, c - side * 0.5 * arm * n, h - 0.3, al, POLE, c)
            b.next_object()
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.signs * length / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            c = xy + side * (hw + rng.uniform(0.2, 0.8)) * n
            h = rng.uniform(2.0, 2.6)
            b.part(TPL_PRISM, (0.04, 0.04, h + 0.2), 0.0, c, -0.2, self._albedo(rng, POLE), POLE, c)
            w = rng.uniform(0.6, 0.9)
            b.part(TPL_BOX, (0.04, w, w), yaw, c - 0.06 * t, h, self._albedo(rng, SIGN), SIGN, c)
            b.next_object()
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.furniture * length / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            sw = self._edge(s, side) - hw
            c = xy + side * (hw + (rng.uniform(0.4, max(sw - 0.4, 0.5)) if sw > 1.0
                                   else rng.uniform(1.0, 3.0))) * n
            al = self._albedo(rng, OTHER_OBJECT)
            kind = rng.integers(4)
            if kind == 0:  # bin
                r = rng.uniform(0.25, 0.4)
                b.part(TPL_PRISM, (r, r, rng.uniform(0.8, 1.2)), 0.0, c, -0.1, al, OTHER_OBJECT, c)
            elif kind == 1:  # bench: seat and back rest
                b.part(TPL_BOX, (1.8, 0.5, 0.5), yaw, c, -0.05, al, OTHER_OBJECT, c)
                b.part(TPL_BOX, (1.8, 0.08, 0.5), yaw, c + side * 0.25 * n, 0.45, al, OTHER_OBJECT, c)
            elif kind == 2:  # utility cabinet
                b.part(TPL_BOX, (rng.uniform(0.6, 1.2), 0.45, rng.uniform(1.0, 1.6)), yaw, c, -0.1,
                       al, OTHER_OBJECT, c)
            else:  # a row of bollards
                for u in np.arange(rng.integers(2, 6)) * 1.5:
                    b.part(TPL_PRISM, (0.08, 0.08, 1.0), 0.0, c + u * t, -0.1, al, OTHER_OBJECT, c)
            b.next_object()

    def _add_tree(self, b: _Builder, rng, c: np.ndarray, crown: float) -> None:
        """A trunk and a crown of scattered leaves (``crown`` = its radius)."""
        trunk_r = rng.uniform(0.1, 0.18) * np.sqrt(crown)
        trunk_h = rng.uniform(0.8, 2.0) * np.sqrt(crown / 2.0)  # low crowns: the HDL-64E looks 2 deg up at most
        b.part(TPL_PRISM, (trunk_r, trunk_r, trunk_h + 0.6 * crown + 0.2), 0.0, c, -0.2,
               self._albedo(rng, TRUNK), TRUNK, c)
        b.part(TPL_LEAVES0 + int(rng.integers(NUM_LEAF_VARIANTS)),
               (crown, crown * rng.uniform(0.85, 1.0), crown * rng.uniform(0.8, 1.2)),
               rng.uniform(0, 2 * np.pi), c, trunk_h + crown * 0.85, self._albedo(rng, VEGETATION),
               VEGETATION, c)
        b.next_object()

    def _add_bush(self, b: _Builder, rng, c: np.ndarray, yaw: float) -> None:
        """One to three jittered blobs, 0.5-2 m high."""
        for _ in range(int(rng.integers(1, 3))):
            r = rng.uniform(0.4, 1.1)
            h = r * rng.uniform(0.8, 1.6)
            p = c + rng.uniform(-0.8, 0.8, 2)
            b.part(TPL_SPHERE0 + int(rng.integers(NUM_SPHERE_VARIANTS)),
                   (r * rng.uniform(1.0, 1.5), r, 0.5 * h), yaw + rng.uniform(-1, 1), p, 0.4 * h,
                   self._albedo(rng, VEGETATION), VEGETATION, c)
        b.next_object()

    def _vegetation(self, b: _Builder, rng, zone: ZoneConfig, s0: float, s1: float, side: float) -> None:
        """Street trees, garden trees, bushes, far trees and (open roads) belts of trees and
        bushes along the verge."""
        length = s1 - s0
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.trees * length / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            sw = self._edge(s, side) - hw
            crown = rng.uniform(1.5, 3.2)
            # in the sidewalk near the kerb, or on the verge of a road without one
            lat = hw + (rng.uniform(0.5, 1.2) if sw > 1.0 else rng.uniform(1.0, 4.0) + crown)
            lat = max(lat, self.config.corridor_half_width + 1.05 * crown + 0.2)
            self._add_tree(b, rng, xy + side * lat * n, crown)
        for rate, lo, hi in ((zone.garden_trees, 1.5, 10.0), (zone.far_trees, 15.0, 60.0)):
            for s in np.sort(rng.uniform(s0, s1, rng.poisson(rate * length / 100.0))):
                xy, t, n, hw, yaw = self._frame(s, side)
                crown = rng.uniform(1.5, 4.0)
                self._add_tree(b, rng, xy + side * (self._edge(s, side) + crown + rng.uniform(lo, hi)) * n, crown)
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.bushes * length / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            # half in the sidewalk's green strip at the kerb, half in the gardens behind it
            lat = hw + rng.uniform(0.6, 1.0) if rng.random() < 0.6 else self._edge(s, side) + rng.uniform(0.8, 5.0)
            self._add_bush(b, rng, xy + side * max(lat, self.config.corridor_half_width + 1.6) * n, yaw)
        if zone.kerb_hedges > 0:  # low hedges in the green strip at the kerb, 5-25 m long
            s = s0 + rng.uniform(0.0, 10.0)
            while s < s1:
                stretch = rng.uniform(5.0, 25.0)
                if rng.random() < zone.kerb_hedges:
                    hw = self._frame(s, side)[3]
                    lat = max(0.4, self.config.corridor_half_width + 0.1 - hw)
                    self._barrier(b, rng, s, min(s + stretch, s1), side, "hedge", lateral=lat,
                                  from_edge=False, height=rng.uniform(0.5, 1.2), width=rng.uniform(0.5, 0.9))
                s += stretch + rng.uniform(2.0, 10.0)
        if zone.tree_belt > 0:  # stretches of 30-150 m lined by dense trees and undergrowth
            s = s0 + rng.uniform(0.0, 20.0)
            while s < s1:
                stretch = rng.uniform(30.0, 150.0)
                if rng.random() < zone.tree_belt:
                    offset = rng.uniform(*zone.belt_offset)
                    u = s
                    while u < min(s + stretch, s1):
                        xy, t, n, hw, yaw = self._frame(u, side)
                        crown = rng.uniform(2.0, 4.0)
                        lat = self._edge(u, side) + offset + crown + rng.uniform(0.0, 4.0)
                        self._add_tree(b, rng, xy + side * lat * n, crown)
                        if rng.random() < 0.7:
                            self._add_bush(b, rng, xy + side * (lat - crown * rng.uniform(0.3, 1.0)) * n, yaw)
                        u += rng.uniform(2.5, 6.0)
                s += stretch

    def _parked_cars(self, b: _Builder, rng, zone: ZoneConfig, s0: float, s1: float, side: float) -> None:
        """Rows of cars at the kerb (both sides), and some in driveways behind the sidewalk."""
        if zone.parked_cars > 0:
            spacing = 100.0 / zone.parked_cars
            s = s0 + rng.uniform(0.0, spacing)
            while s < s1:
                xy, t, n, hw, yaw = self._frame(s, side)
                # at the kerb (half on the sidewalk where the road is narrow), clear of the corridor
                lat = max(hw - 1.1, self.config.corridor_half_width + 1.05)
                if side > 0:  # and clear of oncoming traffic
                    lat = max(lat, self.config.oncoming_lane_offset + 2.1)
                self._car(b, rng, xy + side * lat * n, yaw + (np.pi if rng.random() < 0.1 else 0.0), CAR)
                # parked cars come in rows: short gaps mostly, long ones sometimes
                s += rng.uniform(4.8, 6.5) if rng.random() < 0.75 else rng.exponential(spacing * 2)
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.driveway_cars * (s1 - s0) / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            along = rng.random() < 0.5
            lat = self._edge(s, side) + rng.uniform(0.5, 2.0) + (1.0 if along else 2.5)
            self._car(b, rng, xy + side * lat * n, yaw + (0.0 if along else 0.5 * np.pi), CAR)

    def _car(self, b: _Builder, rng, c: np.ndarray, yaw: float, cls: int) -> None:
        """A car (body and cabin), one object with its own instance id."""
        L, W = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)
        body_h, cabin_h = rng.uniform(0.6, 0.8), rng.uniform(0.45, 0.6)
        al = self._albedo(rng, cls)
        inst = self._next_instance
        self._next_instance += 1
        b.part(TPL_BOX, (L, W, body_h), yaw, c, 0.3, al, cls, c, loss=0.05, inst=inst)
        t = np.array([np.cos(yaw), np.sin(yaw)])
        b.part(TPL_BOX, (L * 0.55, W * 0.92, cabin_h), yaw, c - 0.05 * L * t, 0.3 + body_h,
               al * 0.7, cls, c, loss=0.5, inst=inst)
        b.next_object()

    # ------------------------------------------------------------------ meshing

    def _mesh_parts(self, idx: np.ndarray, parts: dict[str, np.ndarray]):
        """Triangles ``(F, 3, 3)`` (world frame), albedo, class, loss and instance of parts ``idx``."""
        tris, albedo, cls, loss, inst = [], [], [], [], []
        tpl_of = parts["tpl"][idx]
        for tpl in np.unique(tpl_of):
            sel = idx[tpl_of == tpl]
            v, f = self._templates[int(tpl)]
            scale = np.stack([parts["sx"][sel], parts["sy"][sel], parts["sz"][sel]], 1)
            local = v[None] * scale[:, None, :]  # (m, nv, 3)
            c, s = np.cos(parts["yaw"][sel]), np.sin(parts["yaw"][sel])
            world = np.empty_like(local)
            world[..., 0] = c[:, None] * local[..., 0] - s[:, None] * local[..., 1] + parts["x"][sel, None]
            world[..., 1] = s[:, None] * local[..., 0] + c[:, None] * local[..., 1] + parts["y"][sel, None]
            world[..., 2] = local[..., 2] + parts["z"][sel, None]
            tris.append(world[:, f].reshape(-1, 3, 3))  # (m * nf, 3, 3)
            albedo.append(np.repeat(parts["albedo"][sel], len(f)))
            cls.append(np.repeat(parts["cls"][sel], len(f)))
            loss.append(np.repeat(parts["loss"][sel], len(f)))
            inst.append(np.repeat(parts["inst"][sel], len(f)))
        if not tris:
            empty = np.zeros(0, np.float32)
            return np.zeros((0, 3, 3)), empty, np.zeros(0, np.uint8), empty, np.zeros(0, np.uint16)
        return (np.concatenate(tris), np.concatenate(albedo).astype(np.float32),
                np.concatenate(cls).astype(np.uint8), np.concatenate(loss).astype(np.float32),
                np.concatenate(inst).astype(np.uint16))

    def _ground_tile(self, i: int, j: int):
        ts, cell = self.config.tile_size, self.config.ground_cell
        n = max(1, int(round(ts / cell)))
        gx = i * ts + np.arange(n + 1) * (ts / n)
        gy = j * ts + np.arange(n + 1) * (ts / n)
        X, Y = np.meshgrid(gx, gy, indexing="ij")
        Z = self.ground_height(np.stack([X.ravel(), Y.ravel()], 1)).reshape(n + 1, n + 1)
        V = np.stack([X, Y, Z], -1)
        a, b_, c, d = V[:-1, :-1], V[1:, :-1], V[1:, 1:], V[:-1, 1:]
        tris = np.concatenate([np.stack([a, b_, c], -2).reshape(-1, 3, 3),
                               np.stack([a, c, d], -2).reshape(-1, 3, 3)])
        centre = tris.mean(axis=1)[:, :2]
        _, cls = self.ground_height(centre, with_class=True)
        rng = self._rng(20, i, j)
        lo = np.array([SURFACE_CLASSES[k][1] for k in range(1, 4)])
        hi = np.array([SURFACE_CLASSES[k][2] for k in range(1, 4)])
        # one albedo per tile and class (the road looks uniform), slight per-triangle texture
        base = rng.uniform(lo, hi)
        albedo = base[cls - 1] * rng.uniform(0.9, 1.1, size=len(cls))
        return (tris, albedo.astype(np.float32), cls.astype(np.uint8), np.zeros(len(cls), np.float32),
                np.zeros(len(cls), np.uint16))

    def tile(self, i: int, j: int):
        """Triangles (world frame), albedo, class, loss and instance of tile ``(i, j)`` (cached)."""
        key = (i, j)
        if key in self._tiles:
            self._tiles.move_to_end(key)
            return self._tiles[key]
        g = self._ground_tile(i, j)
        idx = self._tile_index.get(key)
        if idx is not None:
            o = self._mesh_parts(idx, self.parts)
            g = tuple(np.concatenate([a, b]) for a, b in zip(g, o))
        self._tiles[key] = g
        if len(self._tiles) > self._tile_cache:
            self._tiles.popitem(last=False)
        return g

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
        parts = []
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                # distance from the anchor to the tile square
                dx = max(i * ts - anchor_xy[0], 0.0, anchor_xy[0] - (i + 1) * ts)
                dy = max(j * ts - anchor_xy[1], 0.0, anchor_xy[1] - (j + 1) * ts)
                if dx * dx + dy * dy <= radius * radius:
                    parts.append(self.tile(i, j))
        tris = np.concatenate([p[0] for p in parts])
        anchor = np.array([anchor_xy[0], anchor_xy[1], float(np.round(self.route.z.mean()))])
        scene = WindowScene(
            caster=make_raycaster((tris - anchor).astype(np.float32), self.backend),
            anchor=anchor,
            albedo=np.concatenate([p[1] for p in parts]),
            cls=np.concatenate([p[2] for p in parts]),
            loss=np.concatenate([p[3] for p in parts]),
            inst=np.concatenate([p[4] for p in parts]),
        )
        self._scenes[key] = scene
        if len(self._scenes) > 2:
            self._scenes.popitem(last=False)
        return scene

    # ------------------------------------------------------------------ moving vehicles

    def _make_vehicles(self) -> None:
        cfg = self.config
        self._veh = None
        if not cfg.moving_vehicles:
            return
        rng = self._rng(30)
        s_lo, s_hi = self.route.s_frames[0], self.route.s_frames[-1]
        span = max(s_hi - s_lo, 1.0) + 2 * self.sensor.max_range
        n = rng.poisson(cfg.moving_vehicle_rate * span / 100.0)
        meet_s = rng.uniform(s_lo - self.sensor.max_range, s_hi + self.sensor.max_range, n)
        t_meet = np.interp(meet_s, self.route.s_frames, self.times)
        # meeting points beyond the driven ends: extrapolate the clock at 10 m/s
        t_meet = np.where(meet_s < s_lo, self.times[0] - (s_lo - meet_s) / 10.0, t_meet)
        t_meet = np.where(meet_s > s_hi, self.times[-1] + (meet_s - s_hi) / 10.0, t_meet)
        speed = rng.uniform(5.0, 15.0, n)
        b = _Builder()
        self._next_instance = MOVING_INSTANCE0
        for k in range(n):
            self._car(b, rng, np.zeros(2), 0.0, MOVING_CAR)  # object k: group k
        self._veh = dict(meet_s=meet_s, t_meet=t_meet, speed=speed, parts=b.arrays())

    def vehicles_at(self, time: float, position: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """Triangles (world frame), albedo, class, loss and instance of the moving vehicles at ``time``
        within reach of ``position``; None when there are none."""
        if self._veh is None or len(self._veh["speed"]) == 0:
            return None
        v = self._veh
        s = v["meet_s"] - v["speed"] * (time - v["t_meet"])  # oncoming: arc length decreases
        xy, z, t, n = self.route.at(s)
        pos = xy + self.config.oncoming_lane_offset * n
        dist = np.linalg.norm(pos - position[:2], axis=1)
        inside = (s > self.route.s[0]) & (s < self.route.s[-1])
        visible = inside & (dist < self.sensor.max_range + 10.0) & (dist > self.config.corridor_half_width)
        if not np.any(visible):
            return None
        parts = {k: a.copy() for k, a in v["parts"].items()}
        g = parts["group"]
        sel_parts = np.flatnonzero(visible[g])
        yaw = np.arctan2(-t[:, 1], -t[:, 0])
        c, sn = np.cos(yaw[g]), np.sin(yaw[g])
        lx, ly = parts["x"], parts["y"]
        parts["x"] = pos[g, 0] + c * lx - sn * ly
        parts["y"] = pos[g, 1] + sn * lx + c * ly
        parts["yaw"] = parts["yaw"] + yaw[g]
        parts["z"] = z[g] + parts["dz"]
        return self._mesh_parts(sel_parts, parts)
