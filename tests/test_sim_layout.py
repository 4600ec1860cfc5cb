"""The simulator's layout (route, zones, ground, part table) on its own: no meshing, no ray casting."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from eliot_lo.sim import SensorConfig, WorldConfig, ZoneConfig, random_drive
from eliot_lo.sim.layout import PART_COLUMNS, Layout, Part, PartTable, footprint
from eliot_lo.sim.surfaces import WALL
from eliot_lo.sim.templates import TPL_BOX, TPL_PRISM


def build(seed: int, frames: int = 150) -> Layout:
    T, t = random_drive(frames, seed=seed)
    return Layout.build(T, t, SensorConfig(), WorldConfig(), seed)


def test_layout_builds_without_embree_or_trimesh():
    # ray casting (embreex, open3d) and the template meshes (trimesh) cannot be imported
    code = (
        "import sys\n"
        "for m in ('embreex', 'trimesh', 'open3d'): sys.modules[m] = None\n"
        "from eliot_lo.sim import SensorConfig, WorldConfig, random_drive\n"
        "from eliot_lo.sim.layout import Layout\n"
        "T, t = random_drive(150, seed=4)\n"
        "lay = Layout.build(T, t, SensorConfig(), WorldConfig(), 4)\n"
        "print(lay.num_objects, len(lay.parts['x']))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    objects, parts = map(int, out.stdout.split())
    assert parts >= objects > 100


def test_layout_is_deterministic_for_a_seed():
    a, b, other = build(4), build(4), build(5)
    assert set(a.parts) == set(PART_COLUMNS) | {"z"}
    for k in a.parts:
        np.testing.assert_array_equal(a.parts[k], b.parts[k], err_msg=k)
    assert a.zones.names == b.zones.names and a.num_objects == b.num_objects
    xy = np.random.default_rng(0).uniform(-60, 60, (200, 2))
    np.testing.assert_array_equal(a.ground.height(xy), b.ground.height(xy))
    assert len(other.parts["x"]) != len(a.parts["x"]) or not np.array_equal(other.parts["x"], a.parts["x"])


def test_every_part_keeps_clear_of_the_driven_corridor():
    lay = build(6, frames=300)  # turns and stops
    pts, margin, _ = footprint(lay.parts)
    d, _ = lay.route.tree.query(pts, k=1)
    assert np.all(d - margin >= WorldConfig().corridor_half_width)
    # and each part stands on the ground at its object's anchor
    anchor = np.stack([lay.parts["anchor_x"], lay.parts["anchor_y"]], 1)
    np.testing.assert_allclose(lay.parts["z"] - lay.parts["dz"], lay.ground.height(anchor))


def test_part_table_rows_and_objects():
    table = PartTable()
    c = np.array([3.0, 4.0])
    table.add(Part(TPL_BOX, (5.0, 0.25, 1.3), 0.5, c, dz=-0.3, albedo=0.4, cls=WALL, anchor=c))
    table.add(Part(TPL_PRISM, (0.1, 0.1, 2.0), 0.0, c + 1, dz=0.0, albedo=0.3, cls=WALL, anchor=c,
                   loss=0.2, inst=7))
    table.next_object()
    table.add(Part(TPL_BOX, (1.0, 1.0, 1.0), 0.0, c, dz=0.0, albedo=0.5, cls=WALL, anchor=c))
    t = table.arrays()
    assert tuple(t) == PART_COLUMNS
    np.testing.assert_array_equal(t["group"], [0, 0, 1])
    np.testing.assert_array_equal(t["sx"], [5.0, 0.1, 1.0])
    np.testing.assert_array_equal(t["x"], [3.0, 4.0, 3.0])
    np.testing.assert_array_equal(t["inst"], [0, 7, 0])
    assert t["tpl"].dtype == np.int64 and t["loss"].dtype == np.float64


def test_zone_placement_ranges_are_checked():
    with pytest.raises(ValueError, match="gate_width"):
        ZoneConfig(gate_width=(3.0, 1.0))
    assert ZoneConfig(pole_offset=(0.5, 0.5)).pole_offset == (0.5, 0.5)
