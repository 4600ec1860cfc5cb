"""A `rerun <https://rerun.io>`_ recording of odometry runs: ``--rerun FILE.rrd`` / ``--visualize``.

:class:`Recording` is one recording of one command (``eliot odometry``, ``benchmark``,
``demo``): written to a ``.rrd`` file, streamed to a viewer it spawns, or both. The
:class:`~eliot_lo.odometry.pipeline.OdometryPipeline` logs each run into it
(:meth:`Recording.start_run`, then one :meth:`RunLog.frame` per frame, outside the timed
registration), so a benchmark's methods and sequences land side by side. Entities, with
``SEQ`` the dataset's sequence id (``run`` when it has none) and ``METHOD`` the estimator's
name, all in the world frame of the estimate (the LiDAR frame of the run's first scan)::

    world/SEQ/ground_truth          the ground truth of the run's frames, from the run's
                                    first frame (LineStrips3D, static)
    world/SEQ/METHOD/scan           each registered scan placed by its estimated pose,
                                    downsampled to one point per cube of voxel_size (Points3D)
    world/SEQ/METHOD/trajectory     the estimated positions up to the frame (LineStrips3D)
    errors/SEQ/METHOD/translation_m   position error (m) to the ground truth, both from
    errors/SEQ/METHOD/rotation_deg    the run's first frame (Scalars; with ground truth)
    errors/SEQ/METHOD/step_translation_m  frame-to-frame error (RPE over one frame:
    errors/SEQ/METHOD/step_rotation_deg   inv(inv(G_k-1) G_k) inv(P_k-1) P_k)

Timelines: ``frame`` (the dataset's frame index) and ``time`` (seconds since the run's
first scan). Skipped frames log no scan. The file is written under a temporary name beside
``FILE.rrd`` and renamed into place when the command succeeds (:class:`~eliot_lo.io.atomic.Staging`);
a failed or interrupted command leaves no recording.

rerun-sdk is the optional extra ``rerun`` (``pip install "eliot-lo[rerun]"``):
:func:`require_rerun` is the one check, made before any work, with a one-line error that
says what to install.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from eliot_lo.core.geometry import inverse, rotation_angle
from eliot_lo.errors import EliotError

__all__ = [
    "INSTALL_HINT",
    "RECORDING_VOXEL_SIZE",
    "Recording",
    "RunLog",
    "check_recording",
    "has_display",
    "require_rerun",
]

INSTALL_HINT = 'pip install "eliot-lo[rerun]" (or: pip install rerun-sdk)'
RECORDING_VOXEL_SIZE = 0.3  # m: one point per cube of each scan in the recording


def require_rerun(option: str = "--rerun") -> Any:
    """The ``rerun`` module; :class:`EliotError` naming ``option`` and the extra to install
    when rerun-sdk is not installed."""
    try:
        import rerun
    except ImportError:
        raise EliotError(f"{option} needs rerun-sdk, the optional extra 'rerun': {INSTALL_HINT}") from None
    return rerun


def has_display() -> bool:
    """Whether a viewer window can open here: always on macOS and Windows, on other systems
    when ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_recording(path: str | Path | None, visualize: bool, inputs=()) -> bool:
    """The checks of ``--rerun PATH`` / ``--visualize``, made before any work: rerun-sdk is
    installed (:func:`require_rerun`), ``path`` can be written and is none of ``inputs``
    (:func:`eliot_lo.io.paths.check_output_file`), and ``visualize`` without a display needs
    ``path``. Returns whether a viewer is spawned (``visualize`` and a display)."""
    if path is None and not visualize:
        return False
    require_rerun("--rerun" if path is not None else "--visualize")
    if path is not None:
        from eliot_lo.io.paths import check_output_file

        check_output_file(path, "--rerun", inputs=inputs)
    spawn = bool(visualize) and has_display()
    if visualize and not spawn and path is None:
        raise EliotError("--visualize: no display here (DISPLAY is not set); pass --rerun FILE.rrd to "
                         "write the recording and open it elsewhere with `rerun FILE.rrd`")
    return spawn


class Recording:
    """One rerun recording: ``path`` (a ``.rrd`` file, or ``None``) and/or a spawned viewer
    (``visualize``). The checks come first, before any work: rerun must be installed
    (:func:`require_rerun`); ``visualize`` without a display is an error without ``path``
    and a warning with it (the file is still written). Use as a context manager: the file
    is committed when the block succeeds, and removed when it raises. ``voxel_size``: the
    downsampling of the logged scans."""

    def __init__(self, path: str | Path | None = None, *, visualize: bool = False,
                 voxel_size: float = RECORDING_VOXEL_SIZE, application_id: str = "eliot_lo"):
        spawn = check_recording(path, visualize)
        rr = require_rerun()
        if spawn is False and visualize:
            import warnings

            warnings.warn(f"--visualize: no display here; writing the recording {path} only", UserWarning, stacklevel=2)
        if voxel_size <= 0:
            raise EliotError(f"recording voxel size must be > 0, got {voxel_size}")
        self.path = None if path is None else Path(path)
        self.voxel_size = float(voxel_size)
        self._rr = rr
        self._staging = None
        self._runs: set[str] = set()
        self.stream = rr.RecordingStream(application_id)
        sinks = []
        if spawn:
            self.stream.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        if self.path is not None:
            from eliot_lo.io.atomic import Staging

            self._staging = Staging()
            sinks.append(rr.FileSink(str(self._staging.file(self.path))))
        self.stream.set_sinks(*sinks)

    def start_run(self, *, method: str, sequence: str, first_frame: int, timestamps: np.ndarray,
                  gt_poses: np.ndarray | None) -> RunLog:
        """The log of one run: ``method`` over ``sequence`` from dataset frame ``first_frame``,
        ``timestamps`` ``(N,)`` and ground truth ``T_world_lidar`` ``(N, 4, 4)`` (or ``None``)
        of the run's frames. A second run of the same method on the same sequence is refused."""
        seq = _part(sequence or "run")
        name = f"{seq}/{_part(method)}"
        if name in self._runs:
            raise EliotError(f"recording: method {method} on sequence {seq} is already recorded")
        self._runs.add(name)
        return RunLog(self, seq, _part(method), first_frame, timestamps, gt_poses)

    def close(self) -> None:
        """Flush, close the sinks and commit the file (the end of a successful command)."""
        self.stream.flush()
        self.stream.disconnect()
        if self._staging is not None:
            self._staging.commit()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        try:
            if exc_type is None:
                self.close()
            else:
                self.stream.disconnect()
        finally:
            if self._staging is not None:
                self._staging.__exit__(exc_type, *exc)


def _part(name: str) -> str:
    """``name`` as one part of an entity path."""
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in str(name)) or "_"


class RunLog:
    """The log of one run in a :class:`Recording` (see :meth:`Recording.start_run`)."""

    def __init__(self, recording: Recording, seq: str, method: str, first_frame: int,
                 timestamps: np.ndarray, gt_poses: np.ndarray | None):
        self._rr, self._stream = recording._rr, recording.stream
        self._voxel = recording.voxel_size
        self._world, self._errors = f"world/{seq}/{method}", f"errors/{seq}/{method}"
        self._first = int(first_frame)
        self._t = np.asarray(timestamps, dtype=np.float64)
        self._gt = None if gt_poses is None else inverse(gt_poses[0]) @ np.asarray(gt_poses, dtype=np.float64)
        self._positions: list[np.ndarray] = []
        self._last: tuple[int, np.ndarray] | None = None  # (run index, pose) of the last frame
        if self._gt is not None:
            self._stream.log(f"world/{seq}/ground_truth", self._rr.LineStrips3D([self._gt[:, :3, 3]]), static=True)

    def frame(self, i: int, scan: np.ndarray | None, T_world_lidar: np.ndarray, status: str) -> None:
        """Log run frame ``i`` (dataset frame ``first_frame + i``): its ``scan`` (``None``:
        none to show), pose and ``status`` (``ok``, ``failed``, ``skipped``)."""
        from eliot_lo.mapping import voxel_downsample

        rr, log = self._rr, self._stream.log
        T = np.asarray(T_world_lidar, dtype=np.float64)
        self._stream.set_time("frame", sequence=self._first + i)
        self._stream.set_time("time", duration=float(self._t[i] - self._t[0]))
        if scan is not None and status != "skipped":
            pts = voxel_downsample(scan, self._voxel, T_world_lidar=T)
            log(f"{self._world}/scan", rr.Points3D(pts[:, :3]))
        self._positions.append(T[:3, 3].copy())
        log(f"{self._world}/trajectory", rr.LineStrips3D([np.asarray(self._positions)]))
        if self._gt is not None:
            E = inverse(self._gt[i]) @ T
            log(f"{self._errors}/translation_m", rr.Scalars(float(np.linalg.norm(E[:3, 3]))))
            log(f"{self._errors}/rotation_deg", rr.Scalars(float(np.degrees(rotation_angle(E)))))
            if self._last is not None and self._last[0] == i - 1:
                step = inverse(inverse(self._gt[i - 1]) @ self._gt[i]) @ inverse(self._last[1]) @ T
                log(f"{self._errors}/step_translation_m", rr.Scalars(float(np.linalg.norm(step[:3, 3]))))
                log(f"{self._errors}/step_rotation_deg", rr.Scalars(float(np.degrees(rotation_angle(step)))))
        self._last = (i, T)
