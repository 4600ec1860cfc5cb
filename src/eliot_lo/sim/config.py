"""Typed settings of the LiDAR simulator: the sensor model and the procedural world.

Sensor presets follow the manufacturers' data sheets. KITTI's Velodyne HDL-64E (Geiger et
al., "Vision meets robotics: the KITTI dataset", IJRR 2013: 64 beams, 120 m, mounted 1.73 m
above the ground, 10 Hz) is modelled with a measured-style beam table
(:data:`HDL64E_ELEVATIONS_DEG`): two laser blocks, the upper one from +2.0 to -8.33 deg
(~1/3 deg apart), the lower one from -8.83 to -24.33 deg (~1/2 deg apart), with the
irregular spacing of a factory calibration. Choices the data sheets leave open are
settings here:

* without ``elevations_deg`` (the other presets, and ``hdl64_uniform``) beams are spaced
  uniformly between ``elevation_max_deg`` and ``elevation_min_deg``;
* every laser has its own fixed range bias (``range_bias_std``, 1 sigma over the lasers)
  and its own noise level (``range_noise_std`` times a factor in ``1 +- range_noise_spread``),
  both drawn once from ``laser_seed``: the imperfections of one physical sensor, the same
  in every sequence it records (a real HDL-64E's per-laser distance corrections leave
  residuals of a few centimetres);
* the default azimuth resolution is 2048 columns a revolution (0.176 deg), which gives the
  100k-130k points of a real KITTI scan; 1024 is the fast setting for tests and training;
* range noise is Gaussian along the ray (HDL-64E: < 2 cm one sigma); a return is lost at
  random with probability ``dropout`` and always beyond ``max_range`` or at grazing angles
  steeper than ``grazing_limit_deg``;
* weak returns: dark or grazing surfaces are seen less far. The HDL-64E data sheet gives
  120 m for 80 % and 50 m for 10 % reflectivity, i.e. a range limit growing like the square
  root of the reflectance (received power ~ reflectance / r^2). Here the limit is
  ``max_range * min(1, apparent / detection_reference) ** detection_exponent`` with
  ``apparent = albedo * (a + (1 - a) cos(incidence))``; the reference 0.3 keeps KITTI-like
  road returns out to ~55 m.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from eliot_lo.errors import EliotError

__all__ = [
    "HDL64E_ELEVATIONS_DEG",
    "SENSOR_PRESETS",
    "SensorConfig",
    "WorldConfig",
    "ZoneConfig",
    "load_sensor_config",
]


# Beam elevations (deg, top first) of the HDL-64E model: the block limits of the data sheet
# (+2.0 / -8.33 and -8.83 / -24.33 deg), spacing perturbed like a unit's calibration file
# (0.2-0.68 deg steps); not any one sensor's calibration, which KITTI does not publish.
HDL64E_ELEVATIONS_DEG: tuple[float, ...] = (
    # upper block (32 lasers)
    2.000, 1.659, 1.269, 1.029, 0.728, 0.390, -0.044, -0.333, -0.679, -1.016, -1.321, -1.708,
    -2.058, -2.364, -2.708, -2.964, -3.334, -3.627, -3.976, -4.351, -4.718, -5.023, -5.291,
    -5.635, -6.005, -6.305, -6.672, -7.052, -7.248, -7.646, -8.039, -8.330,
    # lower block (32 lasers)
    -8.830, -9.315, -9.784, -10.211, -10.651, -11.328, -11.742, -12.314, -12.928, -13.237,
    -13.811, -14.325, -14.809, -15.360, -15.692, -16.123, -16.729, -17.342, -17.931, -18.271,
    -18.879, -19.332, -19.768, -20.350, -20.825, -21.348, -21.871, -22.270, -22.836, -23.229,
    -23.837, -24.330,
)


class SensorConfig(BaseModel):
    """A spinning multi-beam LiDAR (Velodyne / Ouster style)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = "hdl64"
    num_beams: int = Field(64, ge=1, le=512)
    elevation_max_deg: float = 2.0
    elevation_min_deg: float = -24.8
    elevations_deg: tuple[float, ...] | None = Field(
        None, description="explicit beam elevations (top to bottom); overrides the uniform spacing"
    )
    azimuth_bins: int = Field(2048, ge=8, le=16384, description="columns per revolution")
    max_range: float = Field(120.0, gt=0)
    min_range: float = Field(0.9, ge=0)
    mount_height: float = Field(1.73, gt=0, description="sensor height above the ground (m)")
    rate_hz: float = Field(10.0, gt=0, description="revolutions per second (one scan each)")
    range_noise_std: float = Field(0.02, ge=0, description="Gaussian range noise, 1 sigma (m)")
    range_noise_spread: float = Field(
        0.5, ge=0, lt=1, description="per-laser noise factor drawn in 1 +- spread (fixed per sensor)"
    )
    range_bias_std: float = Field(
        0.02, ge=0, description="per-laser constant range bias, 1 sigma over the lasers (m)"
    )
    laser_seed: int = Field(64, ge=0, description="seed of the per-laser bias and noise levels")
    dropout: float = Field(0.02, ge=0, lt=1, description="probability that a return is lost")
    grazing_limit_deg: float = Field(
        88.5, gt=0, le=90, description="returns at incidence angles above this are lost"
    )
    detection_reference: float = Field(
        0.3, ge=0, le=1,
        description="apparent reflectance (albedo x incidence term) seen out to max_range; 0: off",
    )
    detection_exponent: float = Field(
        0.5, ge=0, description="range limit = max_range * (apparent / reference) ** exponent"
    )
    intensity_noise_std: float = Field(0.03, ge=0)
    intensity_decimals: int | None = Field(2, ge=0, description="round like KITTI's files (0.01)")
    intensity_ambient: float = Field(
        0.35, ge=0, le=1, description="share of reflectance that does not depend on incidence"
    )
    motion_distortion: bool = Field(
        False, description="fire each column at its own time and pose within the sweep"
    )
    rotation: Literal["clockwise", "counterclockwise"] = "clockwise"

    @model_validator(mode="after")
    def _check(self) -> SensorConfig:
        if self.elevations_deg is not None and len(self.elevations_deg) != self.num_beams:
            raise ValueError(
                f"elevations_deg has {len(self.elevations_deg)} angles for {self.num_beams} beams"
            )
        if self.elevation_max_deg < self.elevation_min_deg:
            raise ValueError("elevation_max_deg must be >= elevation_min_deg")
        if self.elevations_deg is not None and np.any(np.diff(self.elevations_deg) >= 0):
            raise ValueError("elevations_deg must decrease strictly (top beam first)")
        if self.min_range >= self.max_range:
            raise ValueError("min_range must be < max_range")
        return self

    def elevations(self) -> np.ndarray:
        """Beam elevations in radians, ``(num_beams,)``, top beam first."""
        if self.elevations_deg is not None:
            return np.deg2rad(np.asarray(self.elevations_deg, dtype=np.float64))
        return np.deg2rad(np.linspace(self.elevation_max_deg, self.elevation_min_deg, self.num_beams))

    def laser_errors(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-laser range bias (m) and noise sigma (m), ``(num_beams,)`` each, fixed by
        ``laser_seed``."""
        rng = np.random.default_rng([self.laser_seed, 0x1A5E])
        bias = rng.normal(0.0, 1.0, self.num_beams) * self.range_bias_std
        factor = 1.0 + self.range_noise_spread * rng.uniform(-1.0, 1.0, self.num_beams)
        return bias, self.range_noise_std * factor

    def azimuths(self) -> np.ndarray:
        """Column azimuths in radians (``atan2(y, x)`` in the LiDAR frame), in firing order.

        A sweep starts and ends behind the vehicle (azimuth pi) and faces forward (0) half way,
        which is when KITTI timestamps a scan; ``clockwise`` seen from above (Velodyne) means
        decreasing azimuth.
        """
        frac = (np.arange(self.azimuth_bins) + 0.5) / self.azimuth_bins
        sign = -1.0 if self.rotation == "clockwise" else 1.0
        return np.pi + sign * 2.0 * np.pi * frac

    def column_time_offsets(self) -> np.ndarray:
        """Firing time of each column relative to the scan timestamp, in ``[-T/2, T/2]`` seconds."""
        frac = (np.arange(self.azimuth_bins) + 0.5) / self.azimuth_bins
        return (frac - 0.5) / self.rate_hz


SENSOR_PRESETS: dict[str, SensorConfig] = {
    # KITTI's Velodyne HDL-64E: the measured-style two-block beam table.
    "hdl64": SensorConfig(
        elevations_deg=HDL64E_ELEVATIONS_DEG, elevation_max_deg=2.0, elevation_min_deg=-24.33
    ),
    # The same with 64 evenly spaced beams from +2 to -24.8 deg (the simulator before the
    # beam table; for comparisons).
    "hdl64_uniform": SensorConfig(name="hdl64_uniform"),
    # Velodyne VLP-16 "Puck": 16 beams +-15 deg, 100 m, 0.2 deg at 10 Hz (1800 columns).
    "vlp16": SensorConfig(
        name="vlp16", num_beams=16, elevation_max_deg=15.0, elevation_min_deg=-15.0,
        azimuth_bins=1800, max_range=100.0, range_noise_std=0.03,
    ),
    # Velodyne HDL-32E: 32 beams +10.67 to -30.67 deg, 100 m, ~0.16 deg (2170 columns).
    "hdl32": SensorConfig(
        name="hdl32", num_beams=32, elevation_max_deg=10.67, elevation_min_deg=-30.67,
        azimuth_bins=2170, max_range=100.0,
    ),
    # Ouster OS1-128 (Rev 7 style): 128 beams +-22.5 deg, 120 m on the data sheet, 2048 columns.
    "os128": SensorConfig(
        name="os128", num_beams=128, elevation_max_deg=22.5, elevation_min_deg=-22.5,
        azimuth_bins=2048, max_range=120.0, range_noise_std=0.015,
    ),
}


def load_sensor_config(
    sensor: str | SensorConfig, *, azimuth_bins: int | None = None, **overrides
) -> SensorConfig:
    """A preset name (``hdl64``, ``hdl64_uniform``, ``vlp16``, ``hdl32``, ``os128``) or a config,
    with overrides."""
    if isinstance(sensor, SensorConfig):
        cfg = sensor
    else:
        key = str(sensor).lower()
        if key not in SENSOR_PRESETS:
            raise EliotError(
                f"unknown sensor {sensor!r}; choose one of {', '.join(SENSOR_PRESETS)}"
            )
        cfg = SENSOR_PRESETS[key]
    if azimuth_bins is not None:
        overrides["azimuth_bins"] = azimuth_bins
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if not overrides:
        return cfg
    try:
        return SensorConfig.model_validate({**cfg.model_dump(), **overrides})
    except ValueError as exc:  # pydantic.ValidationError is a ValueError
        raise EliotError(f"bad sensor setting: {_first_error(exc)}") from None


def _first_error(exc: Exception) -> str:
    errors = getattr(exc, "errors", None)
    if callable(errors):
        e = errors()[0]
        loc = ".".join(str(x) for x in e.get("loc", ()))
        return f"{loc}: {e.get('msg')}" if loc else str(e.get("msg"))
    return str(exc).splitlines()[0]


class ZoneConfig(BaseModel):
    """How densely one kind of stretch (urban street, residential, open road) is furnished,
    and where its objects stand.

    Rates are per 100 m of route and per side of the road; ranges are ``(low, high)`` of a
    uniform draw; ``*_prob`` and ``*_share`` are probabilities per object or stretch. The
    placement fields after ``verge_noise`` are read by :mod:`eliot_lo.sim.layout`. Lateral distances are from the driven path: the road is
    ``road_half_width`` wide each side, then a raised sidewalk of ``sidewalk_width`` behind a
    kerb of ``kerb_height``; building setbacks and plot boundaries are measured from the back
    of the sidewalk (the road edge where there is none).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    road_half_width: tuple[float, float] = (5.0, 7.0)
    lane_shift: float = Field(
        0.0, ge=0, description="road centre this far left of the driven path (right-hand traffic)"
    )
    sidewalk_width: tuple[float, float] = (0.0, 0.0)
    kerb_height: float = Field(0.0, ge=0, le=0.4, description="sidewalk above the road (m); 0: no kerb")
    building_prob: float = Field(0.0, ge=0, le=1, description="share of the frontage built up")
    building_length: tuple[float, float] = (10.0, 30.0)
    building_depth: tuple[float, float] = (8.0, 16.0)
    building_height: tuple[float, float] = (8.0, 20.0)
    building_setback: tuple[float, float] = (2.0, 6.0)
    gap_length: tuple[float, float] = (3.0, 12.0)
    wall_prob: float = Field(0.0, ge=0, le=1, description="share of unbuilt frontage walled or fenced")
    hedge_prob: float = Field(0.0, ge=0, le=1, description="plots fronted by a hedge")
    fence_prob: float = Field(0.0, ge=0, le=1, description="plots fronted by a fence (slats or panels)")
    front_wall_prob: float = Field(0.0, ge=0, le=1, description="plots fronted by a low wall")
    trees: float = Field(0.0, ge=0, description="street trees at the road side")
    garden_trees: float = Field(0.0, ge=0, description="trees in front gardens / behind the verge")
    bushes: float = Field(0.0, ge=0, description="bushes in gardens and on verges")
    kerb_hedges: float = Field(0.0, ge=0, le=1, description="share of the kerb lined by low hedges")
    tree_belt: float = Field(0.0, ge=0, le=1, description="share of the stretch lined by a belt of trees and bushes")
    belt_offset: tuple[float, float] = (3.0, 12.0)
    poles: float = Field(0.0, ge=0)
    signs: float = Field(0.0, ge=0)
    furniture: float = Field(0.0, ge=0, description="bins, benches, cabinets, bollards (other-object)")
    parked_cars: float = Field(0.0, ge=0)
    driveway_cars: float = Field(0.0, ge=0, description="cars parked off the road, in driveways")
    far_trees: float = Field(0.0, ge=0, description="trees far_tree_offset from the road")
    terrain_roughness: float = Field(0.3, ge=0, description="height variation off the road (m)")
    verge_noise: float = Field(0.04, ge=0, description="grass height noise off the road, 1 sigma (m)")

    # placement: where objects stand and how they are spaced (m, from the road edge or the
    # back of the sidewalk as named); the same in every default zone kind
    building_row_gap: tuple[float, float] = (0.3, 3.0)  # between neighbouring buildings
    boundary_offset: tuple[float, float] = (0.1, 0.5)  # plot boundary behind the sidewalk
    open_boundary_offset: tuple[float, float] = (2.0, 8.0)  # the same on open roads
    gate_prob: float = Field(0.6, ge=0, le=1, description="built plots with a gate in the boundary")
    gate_width: tuple[float, float] = (1.0, 3.0)
    guardrail_offset: tuple[float, float] = (0.3, 1.0)  # open roads: behind the road edge
    wall_height: tuple[float, float] = (0.6, 2.2)
    fence_height: tuple[float, float] = (1.0, 2.0)
    slatted_prob: float = Field(0.6, ge=0, le=1, description="fences of slats (else solid panels)")
    hedge_height: tuple[float, float] = (0.8, 2.5)
    hedge_width: tuple[float, float] = (0.6, 1.4)
    pole_offset: tuple[float, float] = (0.3, 1.0)  # behind the road edge
    lamp_prob: float = Field(0.5, ge=0, le=1, description="poles with a lamp arm")
    sign_offset: tuple[float, float] = (0.2, 0.8)  # behind the road edge
    street_tree_offset: tuple[float, float] = (0.5, 1.2)  # in the sidewalk, behind the road edge
    verge_tree_offset: tuple[float, float] = (1.0, 4.0)  # no sidewalk: crown edge behind the road edge
    garden_tree_offset: tuple[float, float] = (1.5, 10.0)  # crown edge behind the sidewalk
    far_tree_offset: tuple[float, float] = (15.0, 60.0)  # crown edge behind the sidewalk
    kerb_bush_share: float = Field(0.6, ge=0, le=1, description="bushes at the kerb (else in gardens)")
    kerb_bush_offset: tuple[float, float] = (0.6, 1.0)  # behind the road edge
    garden_bush_offset: tuple[float, float] = (0.8, 5.0)  # behind the sidewalk
    kerb_hedge_length: tuple[float, float] = (5.0, 25.0)
    kerb_hedge_gap: tuple[float, float] = (2.0, 10.0)
    kerb_hedge_height: tuple[float, float] = (0.5, 1.2)
    kerb_hedge_width: tuple[float, float] = (0.5, 0.9)
    belt_length: tuple[float, float] = (30.0, 150.0)  # a stretch lined by a tree belt
    belt_tree_spacing: tuple[float, float] = (2.5, 6.0)
    belt_bush_prob: float = Field(0.7, ge=0, le=1, description="belt trees with a bush before them")
    parked_row_gap: tuple[float, float] = (4.8, 6.5)  # between the cars of a row at the kerb
    parked_row_share: float = Field(
        0.75, ge=0, le=1, description="gaps between parked cars that continue a row"
    )
    parked_reversed_prob: float = Field(0.1, ge=0, le=1, description="parked cars facing the other way")
    driveway_offset: tuple[float, float] = (0.5, 2.0)  # behind the sidewalk

    @model_validator(mode="after")
    def _check(self) -> ZoneConfig:
        if self.hedge_prob + self.fence_prob + self.front_wall_prob > 1.0 + 1e-9:
            raise ValueError("hedge_prob + fence_prob + front_wall_prob must be <= 1")
        for name, field in type(self).model_fields.items():
            if field.annotation != tuple[float, float]:
                continue
            lo, hi = getattr(self, name)
            if lo > hi or lo < 0:
                raise ValueError(f"{name} must be (low, high) with 0 <= low <= high")
        return self


def _default_zones() -> dict[str, ZoneConfig]:
    # Tuned so that the per-class point shares (benchmarks/sim_class_stats.py) land near
    # SemanticKITTI's on town stretches (>= 50 % structure, >= 20 % vegetation), and open
    # roads keep >= 25 % structure with verges, guard rails and tree belts.
    return {
        "urban": ZoneConfig(
            road_half_width=(4.3, 5.0), lane_shift=0.8, sidewalk_width=(1.8, 3.0), kerb_height=0.12,
            building_prob=0.65, building_length=(10.0, 30.0), building_height=(9.0, 22.0),
            building_setback=(0.5, 5.0), gap_length=(3.0, 12.0), wall_prob=0.6,
            hedge_prob=0.6, fence_prob=0.25, front_wall_prob=0.1,
            trees=12.0, garden_trees=6.0, bushes=50.0, kerb_hedges=0.3, poles=5.0, signs=2.0, furniture=6.0,
            parked_cars=7.5, driveway_cars=1.0, far_trees=3.0, terrain_roughness=0.1,
            verge_noise=0.03,
        ),
        "residential": ZoneConfig(
            road_half_width=(4.2, 5.0), lane_shift=0.8, sidewalk_width=(1.6, 2.8), kerb_height=0.12,
            building_prob=0.5, building_length=(8.0, 16.0), building_depth=(8.0, 12.0),
            building_height=(5.0, 11.0), building_setback=(3.0, 9.0), gap_length=(5.0, 18.0),
            wall_prob=0.7, hedge_prob=0.55, fence_prob=0.3, front_wall_prob=0.1,
            trees=12.0, garden_trees=12.0, bushes=60.0, kerb_hedges=0.35, poles=3.0, signs=1.0, furniture=3.0,
            parked_cars=7.5, driveway_cars=2.0, far_trees=6.0, terrain_roughness=0.3,
            verge_noise=0.04,
        ),
        "open": ZoneConfig(
            road_half_width=(6.0, 8.0), lane_shift=2.5, building_prob=0.03, building_length=(10.0, 25.0),
            building_height=(4.0, 10.0), building_setback=(10.0, 30.0), gap_length=(60.0, 200.0),
            wall_prob=0.8, trees=3.0, garden_trees=4.0, bushes=20.0, tree_belt=0.85,
            belt_offset=(1.0, 6.0), poles=2.5, signs=1.0, furniture=0.5, parked_cars=0.0,
            far_trees=8.0, terrain_roughness=0.8, verge_noise=0.06,
        ),
    }


class WorldConfig(BaseModel):
    """The procedural world built along a trajectory.

    The route is cut into zones of ``zone_length`` metres whose kind is drawn with
    ``zone_weights``, except that a zone driven faster than ``highway_speed`` on average is
    an open road (KITTI 01's highway at ~25 m/s is not a city street); each kind's density
    is a :class:`ZoneConfig`. Static geometry never
    comes closer than ``corridor_half_width`` to the driven path (in the ground plane), so the
    vehicle never drives through anything. Geometry is meshed in square ``tile_size`` tiles
    and ray-cast only within ``max_range`` of the sensor.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    zones: dict[str, ZoneConfig] = Field(default_factory=_default_zones)
    zone_weights: dict[str, float] = Field(
        default_factory=lambda: {"urban": 0.45, "residential": 0.35, "open": 0.2}
    )
    zone_length: tuple[float, float] = (150.0, 500.0)
    first_zone: str | None = Field("urban", description="kind of the first zone (None: random)")
    highway_speed: float | None = Field(
        14.0, gt=0,
        description="zones the ego drives through faster than this (m/s, mean) are 'open' roads",
    )
    corridor_half_width: float = Field(3.0, gt=0)
    tile_size: float = Field(40.0, gt=1)
    ground_cell: float = Field(2.0, gt=0.1, description="ground mesh resolution (m)")
    rebuild_step: float = Field(40.0, gt=1, description="ray-casting window re-centre grid (m)")
    moving_vehicles: bool = False
    moving_vehicle_rate: float = Field(3.0, ge=0, description="oncoming vehicles per 100 m")
    oncoming_lane_offset: float = Field(4.0, description="lateral offset of oncoming traffic (m)")

    @field_validator("zone_weights")
    @classmethod
    def _weights(cls, v: dict[str, float]) -> dict[str, float]:
        if not v or sum(v.values()) <= 0 or min(v.values()) < 0:
            raise ValueError("zone_weights must be non-negative with a positive sum")
        return v

    @model_validator(mode="after")
    def _check(self) -> WorldConfig:
        unknown = (set(self.zone_weights) | ({self.first_zone} - {None})) - set(self.zones)
        if unknown:
            raise ValueError(f"zone kinds without a ZoneConfig: {sorted(unknown)}")
        return self
