"""The LiDAR simulator: KITTI-like scan sequences with exact ground truth.

* :func:`load_trajectory` (``"00"``..``"10"``: KITTI ground truth in the LiDAR frame, a
  poses file, or ``"random"``) -> ``(T_world_lidar, times)``;
* :func:`simulate_sequence` casts a procedural street world (:mod:`.world`) with a spinning
  LiDAR model (:mod:`.sensor`, presets in :mod:`.config`) along it and writes the KITTI
  odometry layout (:mod:`.writer`), with SemanticKITTI per-point labels when asked.

Embree (``embreex``) does the ray casting; see ``benchmarks/bench_simulator.py`` for speed.
"""

from __future__ import annotations

from eliot_lo.sim.config import SENSOR_PRESETS, SensorConfig, WorldConfig, ZoneConfig, load_sensor_config
from eliot_lo.sim.trajectory import load_trajectory, random_drive
from eliot_lo.sim.writer import SequenceSimulator, semantic_kitti_labels, simulate_sequence

__all__ = [
    "SENSOR_PRESETS",
    "SensorConfig",
    "SequenceSimulator",
    "WorldConfig",
    "ZoneConfig",
    "load_sensor_config",
    "load_trajectory",
    "random_drive",
    "semantic_kitti_labels",
    "simulate_sequence",
]
