"""The layout of the world: a table of parts placed along the route, pure numpy.

:meth:`Layout.build` turns a trajectory into the route (:mod:`.route`), the zones and the
ground (:mod:`.ground`) and a table of object parts, all deterministic from ``seed``; it
neither meshes nor ray-casts (that is :mod:`.meshing`, then the world's scenes).

Objects are instances of unit templates (:mod:`.templates`) placed relative to the route's
local frame (tangent, left normal), in layers with their own random streams: the kerb and
sidewalk slabs; the frontage (buildings, plots fronted by hedges, fences or low walls,
guard rails on open roads); street furniture (poles, lamps, signs, bins, benches,
cabinets, bollards); vegetation (street and garden trees, bushes, low kerb-side hedges, far
trees, tree belts); parked cars (rows at the kerb on both sides, driveways), each car with
its own instance id. How densely and where each layer places its objects is the zone's
:class:`~eliot_lo.sim.config.ZoneConfig`; the shapes of the objects are here.

Every part of every object is checked against the whole route with a k-d tree: an object
with any footprint point closer than ``corridor_half_width`` to the route is dropped, so
nothing stands in the driven corridor, also where the route crosses itself or turns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eliot_lo.sim.config import SensorConfig, WorldConfig, ZoneConfig
from eliot_lo.sim.ground import Ground, ZonePlan, plan_zones
from eliot_lo.sim.route import Route
from eliot_lo.sim.surfaces import (
    BUILDING,
    CAR,
    FENCE,
    OTHER_OBJECT,
    POLE,
    SIDEWALK,
    SIGN,
    SURFACE_CLASSES,
    TRUNK,
    VEGETATION,
    WALL,
)
from eliot_lo.sim.templates import (
    BOX_LIKE,
    NUM_HEDGE_VARIANTS,
    NUM_LEAF_VARIANTS,
    NUM_SPHERE_VARIANTS,
    TPL_BOX,
    TPL_HEDGE0,
    TPL_LEAVES0,
    TPL_PRISM,
    TPL_RADIUS,
    TPL_SLATS,
    TPL_SPHERE0,
)

__all__ = ["PART_COLUMNS", "Layout", "Part", "PartTable", "add_car", "world_rng"]

# windows: a return from a facade is lost with this probability (glass passes or mirrors
# the beam away); car cabins lose half of theirs
GLASS_LOSS = (0.1, 0.3)
SIDES = (-1.0, 1.0)  # right, left of the route

# the columns of a part table: the fields of :class:`Part` (``size`` as ``sx, sy, sz``, ``xy``
# as ``x, y``, ``anchor`` as ``anchor_x, anchor_y``) and ``group``, the object's number
PART_COLUMNS = ("tpl", "sx", "sy", "sz", "yaw", "x", "y", "dz", "albedo", "loss", "cls", "group",
                "anchor_x", "anchor_y", "inst")
_INT_COLUMNS = ("tpl", "cls", "group", "inst")


def world_rng(seed: int, *keys: int) -> np.random.Generator:
    """The random stream ``keys`` of the world ``seed`` (zones 1, relief 2, layout layers
    10-14 per zone and side, ground tiles 20, moving vehicles 30)."""
    # zigzag-encode so negative keys (tile indices) are valid seed words
    words = [2 * k if k >= 0 else -2 * k - 1 for k in keys]
    return np.random.default_rng([seed, 0x5717, *words])


def albedo(rng: np.random.Generator, cls: int) -> float:
    """A reflectance drawn from the range of surface class ``cls``."""
    _, lo, hi = SURFACE_CLASSES[cls]
    return float(rng.uniform(lo, hi))


@dataclass(frozen=True)
class Part:
    """One template instance of an object.

    ``tpl`` the template id, ``size`` its scale ``(sx, sy, sz)`` (m), ``yaw`` (rad) about the
    vertical, ``xy`` the centre in the world ground plane, ``dz`` the base height above the
    ground at ``anchor`` (the object's reference point; all parts of an object share it so
    the object stands level), ``albedo``, surface class ``cls``, ``loss`` the probability
    that a return is lost (glass), ``inst`` the instance id (cars; 0 for everything else).
    """

    tpl: int
    size: tuple[float, float, float]
    yaw: float
    xy: np.ndarray
    dz: float
    albedo: float
    cls: int
    anchor: np.ndarray
    loss: float = 0.0
    inst: int = 0


class PartTable:
    """Collects parts grouped into objects; :meth:`arrays` is the table, one column per
    name of :data:`PART_COLUMNS`."""

    def __init__(self) -> None:
        self.cols: dict[str, list] = {k: [] for k in PART_COLUMNS}
        self.group = 0

    def add(self, p: Part) -> None:
        """Add part ``p`` to the current object."""
        row = (p.tpl, p.size[0], p.size[1], p.size[2], p.yaw, p.xy[0], p.xy[1], p.dz, p.albedo,
               p.loss, p.cls, self.group, p.anchor[0], p.anchor[1], p.inst)
        for column, value in zip(self.cols.values(), row):
            column.append(value)

    def next_object(self) -> None:
        """Close the current object; the next part starts a new one."""
        self.group += 1

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=np.int64 if k in _INT_COLUMNS else np.float64)
                for k, v in self.cols.items()}


def add_car(table: PartTable, rng: np.random.Generator, c: np.ndarray, yaw: float, cls: int,
            inst: int) -> None:
    """A car (body and cabin) at ``c`` heading ``yaw``: one object with instance id ``inst``."""
    L, W = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)
    body_h, cabin_h = rng.uniform(0.6, 0.8), rng.uniform(0.45, 0.6)
    al = albedo(rng, cls)
    table.add(Part(TPL_BOX, (L, W, body_h), yaw, c, dz=0.3, albedo=al, cls=cls, anchor=c,
                   loss=0.05, inst=inst))
    t = np.array([np.cos(yaw), np.sin(yaw)])
    table.add(Part(TPL_BOX, (L * 0.55, W * 0.92, cabin_h), yaw, c - 0.05 * L * t, dz=0.3 + body_h,
                   albedo=al * 0.7, cls=cls, anchor=c, loss=0.5, inst=inst))
    table.next_object()


def footprint(parts: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground-plane sample points of every part: ``(points (P, 2), margin (P,), part (P,))``.

    Boxes and fence panels: their outline every <= 1 m (margin 0); prisms, spheres and
    crowns: the centre with their radius as margin.
    """
    pts, margin, owner = [], [], []
    box = np.flatnonzero(np.isin(parts["tpl"], BOX_LIKE))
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
    round_ = np.flatnonzero(~np.isin(parts["tpl"], BOX_LIKE))
    if len(round_):
        radius = np.array([TPL_RADIUS[int(t)] for t in parts["tpl"][round_]])
        pts.append(np.stack([parts["x"][round_], parts["y"][round_]], 1))
        margin.append(radius * np.maximum(parts["sx"][round_], parts["sy"][round_]))
        owner.append(round_)
    if not pts:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64)
    return np.concatenate(pts), np.concatenate(margin), np.concatenate(owner)


@dataclass
class Layout:
    """Everything of the world that is not a mesh: ``route``, ``zones``, ``ground`` and
    ``parts``, the part table (columns of :data:`PART_COLUMNS` plus ``z``, the world height
    of each part's base) of the objects clear of the corridor; ``num_objects`` of them."""

    route: Route
    zones: ZonePlan
    ground: Ground
    parts: dict[str, np.ndarray]
    num_objects: int

    @classmethod
    def build(cls, T_world_lidar: np.ndarray, times: np.ndarray, sensor: SensorConfig,
              world: WorldConfig, seed: int) -> Layout:
        """The layout along ``T_world_lidar`` ``(N, 4, 4)`` driven at ``times`` ``(N,)``.

        The route is extended by ``sensor.max_range + 40 m`` at both ends (so the sensor sees
        a road ahead and behind) on the ground ``sensor.mount_height`` below the sensor.
        """
        route = Route.from_trajectory(T_world_lidar, sensor.mount_height, sensor.max_range + 40.0)
        zones = plan_zones(route, times, world, world_rng(seed, 1))
        ground = Ground(route, zones, world.ground_cell, seed, world_rng(seed, 2))
        parts = _Placer(route, zones, world).place(seed)
        keep = _clear_of_corridor(parts, route, world.corridor_half_width)
        parts = {k: v[keep] for k, v in parts.items()}
        # base heights from the ground at each object's anchor
        anchor = np.stack([parts["anchor_x"], parts["anchor_y"]], 1)
        z0 = ground.height(anchor) if len(anchor) else np.zeros(0)
        parts["z"] = z0 + parts["dz"]
        num_objects = int(len(np.unique(parts["group"]))) if len(parts["group"]) else 0
        return cls(route=route, zones=zones, ground=ground, parts=parts, num_objects=num_objects)


def _clear_of_corridor(parts: dict[str, np.ndarray], route: Route, half_width: float) -> np.ndarray:
    """Parts whose whole object keeps ``half_width`` from every route sample."""
    n = len(parts["tpl"])
    if n == 0:
        return np.zeros(0, dtype=bool)
    pts, margin, owner = footprint(parts)
    d, _ = route.tree.query(pts, k=1)
    bad_part = np.zeros(n, dtype=bool)
    np.logical_or.at(bad_part, owner, d - margin < half_width)
    bad_group = np.zeros(parts["group"].max() + 1, dtype=bool)
    bad_group[parts["group"][bad_part]] = True
    return ~bad_group[parts["group"]]


class _Placer:
    """Places the objects of every zone and side, layer by layer, into one part table."""

    def __init__(self, route: Route, zones: ZonePlan, config: WorldConfig):
        self.route = route
        self.zones = zones
        self.config = config
        self.table = PartTable()
        self._next_instance = 1  # parked cars; moving vehicles count from MOVING_INSTANCE0

    def place(self, seed: int) -> dict[str, np.ndarray]:
        b = self.table
        for zi, name in enumerate(self.zones.names):
            zone = self.config.zones[name]
            s0, s1 = self.zones.bounds[zi], min(self.zones.bounds[zi + 1], self.route.s[-1])
            if s1 <= s0:
                continue
            for side_i, side in enumerate(SIDES):
                # one random stream per layer, so that retuning one layer keeps the others
                self._kerb(b, world_rng(seed, 10, zi, side_i), zone, s0, s1, side)
                self._frontage(b, world_rng(seed, 11, zi, side_i), zone, s0, s1, side)
                self._street_furniture(b, world_rng(seed, 12, zi, side_i), zone, s0, s1, side)
                self._vegetation(b, world_rng(seed, 13, zi, side_i), zone, s0, s1, side)
                self._parked_cars(b, world_rng(seed, 14, zi, side_i), zone, s0, s1, side)
        return b.arrays()

    # ------------------------------------------------------------------ the route's frame

    def _frame(self, s: float, side: float):
        """Route point, tangent, left normal, the road's half width on ``side`` (-1 right,
        +1 left) and the heading at arc length ``s``."""
        xy, z, t, n = self.route.at(np.array([s]))
        hw = float(np.interp(s, self.route.s, self.zones.road_hw)
                   + side * np.interp(s, self.route.s, self.zones.lane_shift))
        return xy[0], t[0], n[0], hw, float(np.arctan2(t[0, 1], t[0, 0]))

    def _edge(self, s: float, side: float) -> float:
        """Lateral distance of the back of the sidewalk on ``side`` (the road edge where there is
        none)."""
        return self._frame(s, side)[3] + float(np.interp(s, self.route.s, self.zones.sidewalk))

    @staticmethod
    def _along(s0: float, s1: float, piece: float):
        """``(a, e, mid)`` pieces of at most ``piece`` metres covering ``[s0, s1]``."""
        n = max(1, int(np.ceil((s1 - s0) / piece)))
        for k in range(n):
            a, e = s0 + k * piece, min(s0 + (k + 1) * piece, s1)
            if e - a >= 0.3:
                yield a, e, 0.5 * (a + e)

    # ------------------------------------------------------------------ layers

    def _kerb(self, b: PartTable, rng, zone: ZoneConfig, s0: float, s1: float, side: float) -> None:
        """The raised sidewalk: slabs ``kerb_height`` above the road, 3 m long, whose road-side
        face is the kerb."""
        if zone.kerb_height <= 0:
            return
        al = albedo(rng, SIDEWALK)
        for a, e, mid in self._along(s0, s1, 3.0):
            xy, t, n, hw, yaw = self._frame(mid, side)
            sw = self._edge(mid, side) - hw
            if sw < 0.5:
                continue
            c = xy + side * (hw + 0.5 * sw) * n
            b.add(Part(TPL_BOX, (e - a + 0.05, sw, zone.kerb_height + 0.25), yaw, c, dz=-0.25,
                       albedo=al * rng.uniform(0.95, 1.05), cls=SIDEWALK, anchor=c))
            b.next_object()

    def _boundary_kind(self, rng, zone: ZoneConfig) -> str | None:
        u = rng.random()
        for kind, p in (("hedge", zone.hedge_prob), ("fence", zone.fence_prob), ("wall", zone.front_wall_prob)):
            if u < p:
                return kind
            u -= p
        return None

    def _frontage(self, b: PartTable, rng, zone: ZoneConfig, s0: float, s1: float, side: float) -> None:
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
                    s += rng.uniform(*zone.building_row_gap)
                depth = rng.uniform(*zone.building_depth)
                height = rng.uniform(*zone.building_height)
                setback = rng.uniform(*zone.building_setback)
                mid = s + 0.5 * length
                xy, t, n, hw, yaw = self._frame(mid, side)
                c = xy + side * (self._edge(mid, side) + setback + 0.5 * depth) * n
                b.add(Part(TPL_BOX, (length, depth, height + 1.0), yaw, c, dz=-1.0,
                           albedo=albedo(rng, BUILDING), cls=BUILDING, anchor=c,
                           loss=rng.uniform(*GLASS_LOSS)))
                b.next_object()
            else:
                length = rng.uniform(*zone.gap_length)
                setback = 10.0
                if open_road and rng.random() < zone.wall_prob:
                    self._barrier(b, rng, s, min(s + length, s1), side, zone, "guardrail",
                                  lateral=rng.uniform(*zone.guardrail_offset), from_edge=False)
            e = min(s + length, s1)
            kind = self._boundary_kind(rng, zone) if setback > 1.5 else None
            if kind is None and not built and not open_road and rng.random() < zone.wall_prob:
                kind = "wall" if rng.random() < 0.5 else "fence"
            if kind is not None:
                lateral = rng.uniform(*(zone.open_boundary_offset if open_road else zone.boundary_offset))
                gate = rng.uniform(*zone.gate_width) if built and rng.random() < zone.gate_prob else 0.0
                self._barrier(b, rng, s, e - gate, side, zone, kind, lateral=lateral)
            s += length
            built_prev = built

    def _barrier(self, b: PartTable, rng, s0: float, s1: float, side: float, zone: ZoneConfig,
                 kind: str, *, lateral: float, from_edge: bool = True, height: float | None = None,
                 width: float | None = None) -> None:
        """A hedge, fence (slatted or solid panels), wall or guard rail along ``[s0, s1]``,
        ``lateral`` metres behind the sidewalk (``from_edge``) or the road edge, in pieces that
        follow the road."""
        # every default is drawn, used or not, so that one kind's draws do not shift the others
        h_default = {"wall": rng.uniform(*zone.wall_height), "fence": rng.uniform(*zone.fence_height),
                     "guardrail": 0.8, "hedge": rng.uniform(*zone.hedge_height)}[kind]
        height = h_default if height is None else height
        cls = {"wall": WALL, "hedge": VEGETATION}.get(kind, FENCE)
        al = albedo(rng, cls)
        slatted = kind == "fence" and rng.random() < zone.slatted_prob
        w_default = rng.uniform(*zone.hedge_width)
        width = w_default if width is None else width
        for a, e, mid in self._along(s0, s1, 5.0):
            xy, t, n, hw, yaw = self._frame(mid, side)
            base = self._edge(mid, side) if from_edge else hw
            L = e - a + 0.05
            c = xy + side * (base + lateral) * n
            if kind == "hedge":  # an irregular piece (bumpy sides and top), slightly overlapping
                c = c + side * 0.5 * width * n
                b.add(Part(TPL_HEDGE0 + int(rng.integers(NUM_HEDGE_VARIANTS)),
                           (L + 0.3, width * rng.uniform(0.9, 1.1), height * rng.uniform(0.9, 1.1)),
                           yaw + (np.pi if rng.random() < 0.5 else 0.0), c, dz=-0.05,
                           albedo=al * rng.uniform(0.9, 1.1), cls=VEGETATION, anchor=c))
                b.next_object()
                continue
            if kind == "wall":  # 25 cm thick, its foot 30 cm into the ground
                b.add(Part(TPL_BOX, (L, 0.25, height + 0.3), yaw, c, dz=-0.3, albedo=al, cls=WALL,
                           anchor=c))
            elif kind == "fence" and not slatted:  # solid panels
                b.add(Part(TPL_BOX, (L, 0.05, height + 0.1), yaw, c, dz=-0.1, albedo=al, cls=FENCE,
                           anchor=c))
            elif kind == "fence":  # slatted panels between posts, 2.5 m apart
                n_panel = max(1, int(round(L / 2.5)))
                for k in range(n_panel):
                    p = c + ((k + 0.5) / n_panel - 0.5) * L * t
                    b.add(Part(TPL_SLATS, (L / n_panel, 0.05, height), yaw, p, dz=0.0, albedo=al,
                               cls=FENCE, anchor=c))
                    b.add(Part(TPL_BOX, (0.08, 0.08, height + 0.2), yaw, p - 0.5 * L / n_panel * t,
                               dz=-0.2, albedo=al, cls=FENCE, anchor=c))
            else:  # guard rail: a rail on posts 4 m apart
                b.add(Part(TPL_BOX, (L, 0.05, 0.3), yaw, c, dz=0.45, albedo=al, cls=FENCE, anchor=c))
                for u in np.arange(-0.5 * L, 0.5 * L, 4.0):
                    b.add(Part(TPL_BOX, (0.08, 0.08, 1.0), yaw, c + (u + 0.1) * t, dz=-0.2,
                               albedo=al, cls=FENCE, anchor=c))
            b.next_object()

    def _street_furniture(
        self, b: PartTable, rng, zone: ZoneConfig, s0: float, s1: float, side: float
    ) -> None:
        """Poles (some with a lamp arm), signs, and other objects: bins, benches, cabinets,
        bollards."""
        length = s1 - s0
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.poles * length / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            c = xy + side * (hw + rng.uniform(*zone.pole_offset)) * n
            r, h = rng.uniform(0.08, 0.15), rng.uniform(5.0, 9.0)
            al = albedo(rng, POLE)
            b.add(Part(TPL_PRISM, (r, r, h + 0.2), 0.0, c, dz=-0.2, albedo=al, cls=POLE, anchor=c))
            if rng.random() < zone.lamp_prob:  # lamp arm reaching over the sidewalk towards the road
                arm = rng.uniform(1.0, 2.0)
                b.add(Part(TPL_BOX, (0.12, arm, 0.12), yaw, c - side * 0.5 * arm * n, dz=h - 0.3,
                           albedo=al, cls=POLE, anchor=c))
            b.next_object()
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.signs * length / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            c = xy + side * (hw + rng.uniform(*zone.sign_offset)) * n
            h = rng.uniform(2.0, 2.6)
            b.add(Part(TPL_PRISM, (0.04, 0.04, h + 0.2), 0.0, c, dz=-0.2, albedo=albedo(rng, POLE),
                       cls=POLE, anchor=c))
            w = rng.uniform(0.6, 0.9)
            b.add(Part(TPL_BOX, (0.04, w, w), yaw, c - 0.06 * t, dz=h, albedo=albedo(rng, SIGN),
                       cls=SIGN, anchor=c))
            b.next_object()
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.furniture * length / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            sw = self._edge(s, side) - hw
            c = xy + side * (hw + (rng.uniform(0.4, max(sw - 0.4, 0.5)) if sw > 1.0
                                   else rng.uniform(1.0, 3.0))) * n
            al = albedo(rng, OTHER_OBJECT)
            kind = rng.integers(4)
            if kind == 0:  # bin
                r = rng.uniform(0.25, 0.4)
                b.add(Part(TPL_PRISM, (r, r, rng.uniform(0.8, 1.2)), 0.0, c, dz=-0.1, albedo=al,
                           cls=OTHER_OBJECT, anchor=c))
            elif kind == 1:  # bench: seat and back rest
                b.add(Part(TPL_BOX, (1.8, 0.5, 0.5), yaw, c, dz=-0.05, albedo=al, cls=OTHER_OBJECT,
                           anchor=c))
                b.add(Part(TPL_BOX, (1.8, 0.08, 0.5), yaw, c + side * 0.25 * n, dz=0.45, albedo=al,
                           cls=OTHER_OBJECT, anchor=c))
            elif kind == 2:  # utility cabinet
                b.add(Part(TPL_BOX, (rng.uniform(0.6, 1.2), 0.45, rng.uniform(1.0, 1.6)), yaw, c,
                           dz=-0.1, albedo=al, cls=OTHER_OBJECT, anchor=c))
            else:  # a row of bollards
                for u in np.arange(rng.integers(2, 6)) * 1.5:
                    b.add(Part(TPL_PRISM, (0.08, 0.08, 1.0), 0.0, c + u * t, dz=-0.1, albedo=al,
                               cls=OTHER_OBJECT, anchor=c))
            b.next_object()

    def _add_tree(self, b: PartTable, rng, c: np.ndarray, crown: float) -> None:
        """A trunk and a crown of scattered leaves (``crown`` = its radius)."""
        trunk_r = rng.uniform(0.1, 0.18) * np.sqrt(crown)
        trunk_h = rng.uniform(0.8, 2.0) * np.sqrt(crown / 2.0)  # low crowns: the HDL-64E looks 2 deg up at most
        b.add(Part(TPL_PRISM, (trunk_r, trunk_r, trunk_h + 0.6 * crown + 0.2), 0.0, c, dz=-0.2,
                   albedo=albedo(rng, TRUNK), cls=TRUNK, anchor=c))
        b.add(Part(TPL_LEAVES0 + int(rng.integers(NUM_LEAF_VARIANTS)),
                   (crown, crown * rng.uniform(0.85, 1.0), crown * rng.uniform(0.8, 1.2)),
                   rng.uniform(0, 2 * np.pi), c, dz=trunk_h + crown * 0.85,
                   albedo=albedo(rng, VEGETATION), cls=VEGETATION, anchor=c))
        b.next_object()

    def _add_bush(self, b: PartTable, rng, c: np.ndarray, yaw: float) -> None:
        """One to three jittered blobs, 0.5-2 m high."""
        for _ in range(int(rng.integers(1, 3))):
            r = rng.uniform(0.4, 1.1)
            h = r * rng.uniform(0.8, 1.6)
            p = c + rng.uniform(-0.8, 0.8, 2)
            b.add(Part(TPL_SPHERE0 + int(rng.integers(NUM_SPHERE_VARIANTS)),
                       (r * rng.uniform(1.0, 1.5), r, 0.5 * h), yaw + rng.uniform(-1, 1), p, dz=0.4 * h,
                       albedo=albedo(rng, VEGETATION), cls=VEGETATION, anchor=c))
        b.next_object()

    def _vegetation(self, b: PartTable, rng, zone: ZoneConfig, s0: float, s1: float, side: float) -> None:
        """Street trees, garden trees, bushes, far trees and (open roads) belts of trees and
        bushes along the verge."""
        length = s1 - s0
        corridor = self.config.corridor_half_width
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.trees * length / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            sw = self._edge(s, side) - hw
            crown = rng.uniform(1.5, 3.2)
            # in the sidewalk near the kerb, or on the verge of a road without one
            lat = hw + (rng.uniform(*zone.street_tree_offset) if sw > 1.0
                        else rng.uniform(*zone.verge_tree_offset) + crown)
            lat = max(lat, corridor + 1.05 * crown + 0.2)
            self._add_tree(b, rng, xy + side * lat * n, crown)
        for rate, (lo, hi) in ((zone.garden_trees, zone.garden_tree_offset),
                               (zone.far_trees, zone.far_tree_offset)):
            for s in np.sort(rng.uniform(s0, s1, rng.poisson(rate * length / 100.0))):
                xy, t, n, hw, yaw = self._frame(s, side)
                crown = rng.uniform(1.5, 4.0)
                self._add_tree(b, rng, xy + side * (self._edge(s, side) + crown + rng.uniform(lo, hi)) * n, crown)
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.bushes * length / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            # in the sidewalk's green strip at the kerb, or in the gardens behind it
            lat = (hw + rng.uniform(*zone.kerb_bush_offset) if rng.random() < zone.kerb_bush_share
                   else self._edge(s, side) + rng.uniform(*zone.garden_bush_offset))
            self._add_bush(b, rng, xy + side * max(lat, corridor + 1.6) * n, yaw)
        if zone.kerb_hedges > 0:  # low hedges in the green strip at the kerb
            s = s0 + rng.uniform(0.0, 10.0)
            while s < s1:
                stretch = rng.uniform(*zone.kerb_hedge_length)
                if rng.random() < zone.kerb_hedges:
                    hw = self._frame(s, side)[3]
                    lat = max(0.4, corridor + 0.1 - hw)
                    self._barrier(b, rng, s, min(s + stretch, s1), side, zone, "hedge", lateral=lat,
                                  from_edge=False, height=rng.uniform(*zone.kerb_hedge_height),
                                  width=rng.uniform(*zone.kerb_hedge_width))
                s += stretch + rng.uniform(*zone.kerb_hedge_gap)
        if zone.tree_belt > 0:  # stretches lined by dense trees and undergrowth
            s = s0 + rng.uniform(0.0, 20.0)
            while s < s1:
                stretch = rng.uniform(*zone.belt_length)
                if rng.random() < zone.tree_belt:
                    offset = rng.uniform(*zone.belt_offset)
                    u = s
                    while u < min(s + stretch, s1):
                        xy, t, n, hw, yaw = self._frame(u, side)
                        crown = rng.uniform(2.0, 4.0)
                        lat = self._edge(u, side) + offset + crown + rng.uniform(0.0, 4.0)
                        self._add_tree(b, rng, xy + side * lat * n, crown)
                        if rng.random() < zone.belt_bush_prob:
                            self._add_bush(b, rng, xy + side * (lat - crown * rng.uniform(0.3, 1.0)) * n, yaw)
                        u += rng.uniform(*zone.belt_tree_spacing)
                s += stretch

    def _parked_cars(self, b: PartTable, rng, zone: ZoneConfig, s0: float, s1: float, side: float) -> None:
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
                self._car(b, rng, xy + side * lat * n,
                          yaw + (np.pi if rng.random() < zone.parked_reversed_prob else 0.0))
                # parked cars come in rows: short gaps mostly, long ones sometimes
                s += (rng.uniform(*zone.parked_row_gap) if rng.random() < zone.parked_row_share
                      else rng.exponential(spacing * 2))
        for s in np.sort(rng.uniform(s0, s1, rng.poisson(zone.driveway_cars * (s1 - s0) / 100.0))):
            xy, t, n, hw, yaw = self._frame(s, side)
            along = rng.random() < 0.5
            lat = self._edge(s, side) + rng.uniform(*zone.driveway_offset) + (1.0 if along else 2.5)
            self._car(b, rng, xy + side * lat * n, yaw + (0.0 if along else 0.5 * np.pi))

    def _car(self, b: PartTable, rng, c: np.ndarray, yaw: float) -> None:
        add_car(b, rng, c, yaw, CAR, self._next_instance)
        self._next_instance += 1
