"""Stream a simulated sequence to disk in the KITTI odometry layout.

:func:`simulate_sequence` writes::

    ROOT/sequences/XX/velodyne/NNNNNN.bin   float32 x, y, z, intensity (LiDAR frame)
    ROOT/sequences/XX/labels/NNNNNN.label   with labels=True: SemanticKITTI uint32 per point,
                                            class id | instance id << 16 (eliot_lo.io.labels)
    ROOT/sequences/XX/calib.txt             KITTI's real calibration of sequences 00-02
    ROOT/sequences/XX/times.txt             the trajectory's timestamps
    ROOT/poses/XX.txt                       ground truth in KITTI's camera frame,
                                            P = Tr @ T_world_lidar @ inv(Tr)

so that :class:`eliot_lo.io.kitti.KittiSequence` reads back ``gt_poses`` equal to the
``T_world_lidar`` simulated (up to the 13 significant digits of the text file).

Nothing is half-written: the sequence is built in a hidden temporary folder next to the
destination (``ROOT/sequences/.XX.tmp-*``) and renamed into place at the end, together with
the poses file; on any error (or Ctrl-C) the temporary files are removed. Scans are
written as they are simulated, so memory does not grow with the sequence length.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time as _time
import warnings
from pathlib import Path

import numpy as np

from eliot_lo.errors import EliotError
from eliot_lo.io.atomic import commit, make_temp_dir, remove_stale, replace_dir
from eliot_lo.sim.config import SensorConfig, WorldConfig, load_sensor_config
from eliot_lo.sim.route import MAX_CLIMB, steepest_climb
from eliot_lo.sim.sensor import LidarSensor, Scan, constant_velocity
from eliot_lo.sim.surfaces import SEMANTIC_KITTI_IDS
from eliot_lo.sim.trajectory import kitti_calib_00_02
from eliot_lo.sim.world import StreetWorld

__all__ = ["SequenceSimulator", "semantic_kitti_labels", "simulate_sequence"]


class SequenceSimulator:
    """World + sensor along one trajectory; :meth:`scan` simulates frame ``k``.

    Each frame draws its noise from its own generator ``default_rng([seed, k])``, so a frame
    is the same whether it is simulated alone or as part of the whole sequence.
    """

    def __init__(
        self,
        T_world_lidar: np.ndarray,
        times: np.ndarray | None = None,
        *,
        sensor: str | SensorConfig = "hdl64",
        azimuth_bins: int | None = None,
        world: WorldConfig | None = None,
        seed: int = 0,
        motion_distortion: bool | None = None,
        moving_vehicles: bool | None = None,
        backend: str = "embree",
        threads: int | None = None,
    ):
        T = np.asarray(T_world_lidar, dtype=np.float64)
        if T.ndim == 2 and T.shape == (4, 4):
            T = T[None]
        if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
            raise EliotError(f"T_world_lidar must have shape (N, 4, 4) with N >= 1, got {T.shape}")
        if not np.all(np.isfinite(T)):
            raise EliotError("T_world_lidar has non-finite values")
        if int(seed) < 0:
            raise EliotError(f"seed must be a non-negative integer, got {seed}")
        cfg = load_sensor_config(sensor, azimuth_bins=azimuth_bins, motion_distortion=motion_distortion)
        world = world if world is not None else WorldConfig()
        if moving_vehicles is not None:
            world = world.model_copy(update={"moving_vehicles": bool(moving_vehicles)})
        if times is None:
            times = np.arange(len(T), dtype=np.float64) / cfg.rate_hz
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        if len(times) != len(T):
            raise EliotError(f"{len(times)} timestamps for {len(T)} poses")
        if not np.all(np.isfinite(times)):
            raise EliotError("timestamps must be finite")
        self.T_world_lidar = T
        self.times = times
        self.seed = int(seed)
        self.sensor_config = cfg
        self.world = StreetWorld(T, times, cfg, world, seed=self.seed, backend=backend, threads=threads)
        self.sensor = LidarSensor(cfg)

    def __len__(self) -> int:
        return len(self.T_world_lidar)

    def scan(self, k: int) -> Scan:
        """The scan of frame ``k``."""
        rng = np.random.default_rng([self.seed, 0x5CA7, int(k)])
        velocity = None
        if self.sensor_config.motion_distortion:
            velocity = constant_velocity(self.T_world_lidar, self.times, k)
        return self.sensor.scan(
            self.world, self.T_world_lidar[k], rng, time=float(self.times[k]), velocity=velocity
        )


def semantic_kitti_labels(scan: Scan) -> tuple[np.ndarray, np.ndarray]:
    """SemanticKITTI class ids ``(N,)`` and instance ids ``(N,)`` (uint16) of a scan's points."""
    return _SEMANTIC_LUT[scan.label], scan.instance.astype(np.uint16)


_SEMANTIC_LUT = np.zeros(256, np.uint16)  # surface class -> SemanticKITTI id (0: unlabeled)
for _cls, _sk in SEMANTIC_KITTI_IDS.items():
    _SEMANTIC_LUT[_cls] = _sk


def _check_destination(root: Path, seq: str, overwrite: bool, labels: bool = False) -> None:
    seq_dir = root / "sequences" / seq
    poses = root / "poses" / f"{seq}.txt"
    if seq_dir.exists() and not seq_dir.is_dir():
        raise EliotError("output sequence path exists and is not a folder", path=seq_dir)
    velo = seq_dir / "velodyne"
    if labels and not overwrite and velo.is_dir() and any(velo.glob("*.bin")) and not (seq_dir / "labels").is_dir():
        raise EliotError(
            "the sequence has scans but no labels; labels are written only together with their "
            "scans: pass overwrite=True (--overwrite) to simulate it again with labels",
            path=seq_dir,
        )
    nonempty = seq_dir.is_dir() and any(seq_dir.iterdir())
    if (nonempty or poses.exists()) and not overwrite:
        where = seq_dir if nonempty else poses
        raise EliotError(
            "output sequence already exists; pass overwrite=True (--overwrite) to replace it",
            path=where,
        )
    if poses.exists() and not poses.is_file():
        raise EliotError("output poses path exists and is not a file", path=poses)


def simulate_sequence(
    root: str | Path,
    sequence_id: str | int,
    T_world_lidar: np.ndarray,
    times: np.ndarray | None = None,
    *,
    sensor: str | SensorConfig = "hdl64",
    azimuth_bins: int | None = None,
    seed: int = 0,
    overwrite: bool = False,
    progress: bool = False,
    world: WorldConfig | None = None,
    motion_distortion: bool | None = None,
    moving_vehicles: bool | None = None,
    backend: str = "embree",
    labels: bool = False,
    threads: int | None = None,
) -> Path:
    """Simulate scans along ``T_world_lidar`` ``(N, 4, 4)`` and write the KITTI layout.

    ``times`` defaults to the sensor's rate (10 Hz). ``sensor`` is a preset name (``hdl64``,
    ``vlp16``, ``hdl32``, ``os128``) or a :class:`SensorConfig`; ``azimuth_bins``,
    ``motion_distortion`` and ``moving_vehicles`` override the preset / world settings when
    given; ``threads``: ray-casting threads (default every core, at most 8; the files are
    the same for any number). ``labels`` also writes SemanticKITTI ``labels/NNNNNN.label`` files (what each
    point hit, car instance ids). Same arguments and seed give byte-identical files. Refuses
    an existing non-empty sequence (or poses file) unless ``overwrite``. Returns the sequence
    folder ``ROOT/sequences/XX``.
    """
    from eliot_lo.io.labels import write_label_file
    from eliot_lo.io.kitti import (
        sequence_name,
        write_calib,
        write_poses_camera_frame,
        write_times,
        write_velodyne_bin,
    )

    root = Path(root)
    seq = sequence_name(sequence_id)
    if not seq or "/" in seq or seq.startswith("."):
        raise EliotError(f"bad sequence id {sequence_id!r}")
    _check_destination(root, seq, overwrite, labels)
    sim = SequenceSimulator(
        T_world_lidar, times, sensor=sensor, azimuth_bins=azimuth_bins, world=world, seed=seed,
        motion_distortion=motion_distortion, moving_vehicles=moving_vehicles, backend=backend,
        threads=threads,
    )
    climb, at = steepest_climb(sim.T_world_lidar)
    if climb > MAX_CLIMB:
        warnings.warn(f"the trajectory climbs {100 * climb:.0f} % near frame {at} (roads stay below "
                      f"{100 * MAX_CLIMB:.0f} %): the simulated ground cannot follow it there, and the "
                      "scans see it from below", stacklevel=2)  # fmt: skip
    calib = kitti_calib_00_02()
    seq_parent = root / "sequences"
    made = [d for d in (root, seq_parent, root / "poses") if not d.exists()]  # removed on failure
    seq_parent.mkdir(parents=True, exist_ok=True)
    (root / "poses").mkdir(parents=True, exist_ok=True)
    remove_stale(seq_parent / seq)
    tmp = make_temp_dir(seq_parent, f".{seq}.tmp-", dest=seq_parent / seq)
    tmp_poses = tmp / "poses.txt"
    try:
        velo = tmp / "velodyne"
        velo.mkdir()
        if labels:
            (tmp / "labels").mkdir()
        write_calib(tmp / "calib.txt", calib)
        write_times(tmp / "times.txt", sim.times)
        write_poses_camera_frame(tmp_poses, sim.T_world_lidar, calib)
        with _Progress(len(sim), f"simulating {seq}", enabled=progress) as bar:
            for k in range(len(sim)):
                scan = sim.scan(k)
                write_velodyne_bin(velo / f"{k:06d}.bin", scan.points)
                if labels:
                    write_label_file(tmp / "labels" / f"{k:06d}.label", *semantic_kitti_labels(scan))
                bar.advance()
        # commit: the sequence folder (refused when another run wrote it meanwhile, unless
        # overwrite), then its poses file; a signal in between is held until both are done
        dest = seq_parent / seq
        with commit():
            moved = seq_parent / f".{seq}.tmp-{os.getpid()}-poses.txt"  # out of the folder renamed
            os.replace(tmp_poses, moved)
            tmp_poses = moved
            replace_dir(tmp, dest, overwrite=overwrite)
            os.replace(tmp_poses, root / "poses" / f"{seq}.txt")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        Path(tmp_poses).unlink(missing_ok=True)
        for d in reversed(made):  # the folders this call created, when still empty
            with contextlib.suppress(OSError):
                d.rmdir()
        raise
    return dest


class _Progress:
    """A rich progress bar (frames, frames/s, ETA), or nothing when disabled."""

    def __init__(self, total: int, description: str, *, enabled: bool):
        self.total = total
        self.description = description
        self.enabled = enabled
        self._bar = None

    def __enter__(self) -> _Progress:
        if self.enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("{task.fields[rate]:>6.1f} frames/s"), TimeElapsedColumn(),
                TimeRemainingColumn(),
            )
            self._bar.__enter__()
            self._task = self._bar.add_task(self.description, total=self.total, rate=0.0)
            self._start = _time.perf_counter()
            self._done = 0
        return self

    def advance(self) -> None:
        if self._bar is not None:
            self._done += 1
            rate = self._done / max(_time.perf_counter() - self._start, 1e-9)
            self._bar.update(self._task, advance=1, rate=rate)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)
