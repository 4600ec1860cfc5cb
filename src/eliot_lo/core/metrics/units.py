"""Units of reported values (evo style: enums, not loose strings) and their conversions.

Segment rows keep the devkit's units (fraction, rad/m); the summary values are in the units
of the ELiOT paper and the KITTI leaderboard: ``t_rel`` in %, ``r_rel`` in deg/100 m
(devkit value x 100, and x 180/pi x 100). A value that is not finite (a sequence without
segments) is reported as ``None`` (``null`` in JSON).
"""

from __future__ import annotations

import math
from enum import Enum

__all__ = ["Unit", "FRACTION_TO_PERCENT", "RAD_PER_M_TO_DEG_PER_100M", "finite_or_none"]

RAD_PER_M_TO_DEG_PER_100M = 180.0 / math.pi * 100.0
FRACTION_TO_PERCENT = 100.0


class Unit(str, Enum):
    """Units of reported values (evo style: enums, not loose strings)."""

    meters = "m"
    degrees = "deg"
    percent = "%"
    deg_per_100m = "deg/100m"
    fraction = "m/m"
    rad_per_m = "rad/m"
    m_per_s = "m/s"


def finite_or_none(x: float) -> float | None:
    """``x`` as a float, or ``None`` when it is missing or not finite (JSON ``null``)."""
    return None if x is None or not math.isfinite(x) else float(x)
