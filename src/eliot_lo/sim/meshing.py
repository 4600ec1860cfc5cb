"""Triangles of the world, one square tile at a time: the ground grid and the object parts.

Every triangle carries an albedo, a surface class (:mod:`.surfaces`), a loss probability
(glass) and an instance id; a mesh is the tuple ``(triangles (F, 3, 3) float64 world frame,
albedo (F,) float32, cls (F,) uint8, loss (F,) float32, inst (F,) uint16)``.
:class:`TileMesher` meshes the ground of a ``tile_size`` tile on the ``ground_cell`` grid
(triangles labelled road, sidewalk or terrain, one albedo per tile and class with a slight
per-triangle texture) and the parts whose centre lies in it, and keeps the last tiles
asked for.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from eliot_lo.sim.config import WorldConfig
from eliot_lo.sim.layout import Layout, world_rng
from eliot_lo.sim.surfaces import SURFACE_CLASSES
from eliot_lo.sim.templates import templates

__all__ = ["MAX_OBJECT_REACH", "TileMesher", "mesh_parts"]

MAX_OBJECT_REACH = 25.0  # m, the largest distance of a triangle from its part's centre (its tile)


def mesh_parts(idx: np.ndarray, parts: dict[str, np.ndarray], tpls: list[tuple[np.ndarray, np.ndarray]]):
    """The mesh of parts ``idx`` of the part table ``parts`` (world ``x, y, z``, ``yaw``, scale
    ``sx, sy, sz``) from the templates ``tpls`` (:func:`~eliot_lo.sim.templates.templates`)."""
    tris, albedo, cls, loss, inst = [], [], [], [], []
    tpl_of = parts["tpl"][idx]
    for tpl in np.unique(tpl_of):
        sel = idx[tpl_of == tpl]
        v, f = tpls[int(tpl)]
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


class TileMesher:
    """The meshes of the tiles of ``layout`` (``config.tile_size`` squares, tile ``(i, j)``
    covering ``[i ts, (i + 1) ts) x [j ts, (j + 1) ts)``); the last ``cache`` kept."""

    def __init__(self, layout: Layout, config: WorldConfig, seed: int, *, cache: int = 192):
        self.layout = layout
        self.config = config
        self.seed = seed
        self._templates = templates()
        parts = layout.parts
        ts = config.tile_size
        tile_i = np.floor(parts["x"] / ts).astype(np.int64)
        tile_j = np.floor(parts["y"] / ts).astype(np.int64)
        # tile -> indices of its parts
        self.index: dict[tuple[int, int], np.ndarray] = {}
        if len(parts["x"]):
            key = tile_i * 1_000_003 + tile_j
            order = np.argsort(key, kind="stable")
            uniq, start = np.unique(key[order], return_index=True)
            ends = np.append(start[1:], len(order))
            for a, e in zip(start, ends):
                i0 = order[a]
                self.index[(int(tile_i[i0]), int(tile_j[i0]))] = order[a:e]
        # tile -> mesh, least recently used first
        self._tiles: OrderedDict[tuple[int, int], tuple[np.ndarray, ...]] = OrderedDict()
        self._cache = cache

    def ground(self, i: int, j: int):
        """The mesh of the ground of tile ``(i, j)``."""
        ts, cell = self.config.tile_size, self.config.ground_cell
        height = self.layout.ground.height
        n = max(1, int(round(ts / cell)))
        gx = i * ts + np.arange(n + 1) * (ts / n)
        gy = j * ts + np.arange(n + 1) * (ts / n)
        X, Y = np.meshgrid(gx, gy, indexing="ij")
        Z = height(np.stack([X.ravel(), Y.ravel()], 1)).reshape(n + 1, n + 1)
        V = np.stack([X, Y, Z], -1)
        a, b_, c, d = V[:-1, :-1], V[1:, :-1], V[1:, 1:], V[:-1, 1:]
        tris = np.concatenate([np.stack([a, b_, c], -2).reshape(-1, 3, 3),
                               np.stack([a, c, d], -2).reshape(-1, 3, 3)])
        centre = tris.mean(axis=1)[:, :2]
        _, cls = height(centre, with_class=True)
        rng = world_rng(self.seed, 20, i, j)
        lo = np.array([SURFACE_CLASSES[k][1] for k in range(1, 4)])
        hi = np.array([SURFACE_CLASSES[k][2] for k in range(1, 4)])
        # one albedo per tile and class (the road looks uniform), slight per-triangle texture
        base = rng.uniform(lo, hi)
        albedo = base[cls - 1] * rng.uniform(0.9, 1.1, size=len(cls))
        return (tris, albedo.astype(np.float32), cls.astype(np.uint8), np.zeros(len(cls), np.float32),
                np.zeros(len(cls), np.uint16))

    def tile(self, i: int, j: int):
        """The mesh of tile ``(i, j)``: its ground, then its parts (cached)."""
        key = (i, j)
        if key in self._tiles:
            self._tiles.move_to_end(key)
            return self._tiles[key]
        g = self.ground(i, j)
        idx = self.index.get(key)
        if idx is not None:
            o = mesh_parts(idx, self.layout.parts, self._templates)
            g = tuple(np.concatenate([a, b]) for a, b in zip(g, o))
        self._tiles[key] = g
        if len(self._tiles) > self._cache:
            self._tiles.popitem(last=False)
        return g
