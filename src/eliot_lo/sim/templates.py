"""Unit meshes that every object of the world is built from, and their footprints.

A part of an object (:class:`~eliot_lo.sim.layout.Part`) names one template by its id
(``TPL_*``) and scales, turns and places it. The templates: a box, a prism (cylinders),
jittered icospheres (bushes), clouds of scattered leaf clumps (tree crowns), extruded
irregular hedge pieces and a slatted fence panel. Their footprints in the ground plane
(:data:`BOX_LIKE`, :data:`TPL_RADIUS`) are all the layout needs to keep the driven corridor
clear; the meshes themselves (:func:`templates`, trimesh for the icospheres) only the
meshing.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = [
    "BOX_LIKE",
    "NUM_HEDGE_VARIANTS",
    "NUM_LEAF_VARIANTS",
    "NUM_SPHERE_VARIANTS",
    "TPL_BOX",
    "TPL_HEDGE0",
    "TPL_LEAVES0",
    "TPL_PRISM",
    "TPL_RADIUS",
    "TPL_SLATS",
    "TPL_SPHERE0",
    "templates",
]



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


def templates() -> list[tuple[np.ndarray, np.ndarray]]:
    """``(vertices (V, 3), faces (F, 3))`` of every template, indexed by template id."""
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
TPL_RADIUS = {TPL_PRISM: 1.0, **{TPL_SPHERE0 + k: 1.25 for k in range(NUM_SPHERE_VARIANTS)},
              **{TPL_LEAVES0 + k: 1.05 for k in range(NUM_LEAF_VARIANTS)}}
BOX_LIKE = (TPL_BOX, TPL_SLATS, *range(TPL_HEDGE0, TPL_HEDGE0 + NUM_HEDGE_VARIANTS))
