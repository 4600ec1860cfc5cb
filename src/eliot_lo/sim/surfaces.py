"""Surface classes of the simulated world: reflectance ranges and SemanticKITTI label ids.

Every triangle of the world carries one of these classes; the sensor draws a return's
reflectance from the class's range (see :mod:`eliot_lo.sim.sensor`) and the writer maps the
class to a SemanticKITTI label (:data:`SEMANTIC_KITTI_IDS`).
"""

from __future__ import annotations

__all__ = [
    "GROUND_CLASSES",
    "MOVING_INSTANCE0",
    "SEMANTIC_KITTI_IDS",
    "SURFACE_CLASSES",
]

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
