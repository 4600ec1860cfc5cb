"""``OdometryPipeline(dataset, estimator, out_dir).run()``: any dataset, any method, one
results folder (after KISS-ICP's ``OdometryPipeline``).

The dataset is anything that keeps the contract of :mod:`eliot_lo.io.dataset` (the
readers there, opened by :func:`eliot_lo.io.factory.open_dataset`), or a plain sequence of
scans (taken by :func:`~eliot_lo.io.dataset.as_dataset` as an in-memory dataset): scans,
timestamps, ground truth ``T_world_lidar`` and ``T_cam0_lidar``, the map of its poses to
the devkit's camera frame, which scores the run and writes ``poses_kitti.txt``.

A frame that cannot be read (the reader raises :class:`~eliot_lo.errors.EliotError` or
``OSError``), that is not a plausible scan (the estimator's check,
:func:`~eliot_lo.odometry.base.as_scan`: coordinates beyond
:data:`~eliot_lo.odometry.base.MAX_COORDINATE`, too few points) or that the method rejects
is reported naming its file, skipped, and its pose carried forward by
constant velocity (:meth:`Estimator.skip_frame`); it is flagged ``skipped`` in
``frames.csv`` and listed in ``metrics.json``. A registration that the method itself gave
up on (small_gicp: too few inliers, a divergence; the constant-velocity guess is kept) is
flagged ``failed``.

Hopeless input is an error (:class:`~eliot_lo.errors.EliotError`, nothing written): fewer
than 2 frames, more than ``max_skipped`` (default 50 %) of the frames skipped (the run stops
as soon as that share is passed), or not one pair of frames registered.

The loop is the estimator base's (:meth:`Estimator.register_many`, one frame at a time, or
``batch_size`` frames for a method with a batched mode), so a frame is skipped or kept by the
same rules however the run is batched. Ground truth is scored in the devkit's frame
(:func:`eliot_lo.io.kitti.kitti_evaluate_lidar`) and the results folder is written by
:func:`eliot_lo.odometry.results.write_results` (described in :mod:`eliot_lo.odometry.results`).

Two optional outputs follow the run frame by frame, outside the timed registration (a
frame's pose is final once registered): the map (``map``,
:class:`~eliot_lo.mapping.VoxelMap`: the frames registered ``ok``, placed by their
estimated poses; :attr:`OdometryResult.map_points`, ``map.ply``) and a rerun recording
(``recording``, :class:`~eliot_lo.odometry.recording.Recording`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from eliot_lo.errors import EliotError
from eliot_lo.io.dataset import Dataset, as_dataset, location
from eliot_lo.io.paths import check_output_dir
from eliot_lo.mapping import MapSettings, VoxelMap
from eliot_lo.odometry.base import Estimator
from eliot_lo.odometry.results import (
    OdometryResult,
    output_frames,
    run_config,
    run_metrics,
    write_results,
)

if TYPE_CHECKING:
    from eliot_lo.odometry.recording import Recording

__all__ = [
    "DEFAULT_MAX_SKIPPED",
    "OdometryPipeline",
    "OdometryResult",
    "output_frames",
]

#: default largest share of skipped frames before a run is given up as hopeless
DEFAULT_MAX_SKIPPED = 0.5
PROGRESS_PERIOD = 0.1  # seconds between progress bar redraws (outside the timed registration)


class OdometryPipeline:
    """Run ``estimator`` over ``dataset`` and write the results folder to ``out_dir``.

    ``frames``: the dataset frames to run (a ``range`` of step 1, e.g. from
    :func:`eliot_lo.io.frames.parse_frames`; ``None``: all of them); ``max_frames``: that
    many of them at most (the one place where the run's frames are bounded). ``max_skipped``: the largest share of skipped frames (0..1) before the
    run is given up as hopeless. ``batch_size > 1`` hands the estimator that many frames at a
    time when it has a batched mode (:attr:`Estimator.batched`, ELiOT); ``None`` takes the
    estimator's own setting (:attr:`Estimator.batch_size`). ``progress``: a rich progress bar
    with the running rate in Hz. ``plots``: write PNG figures when ground truth exists.
    ``run_config``: extra entries for ``config.yaml`` (e.g. the command line).
    ``overwrite``: replace a non-empty ``out_dir`` (refused here, before any work, without).
    ``map``: build the run's map with these settings (``map.ply`` of the results folder,
    :attr:`OdometryResult.map_points`). ``recording``: an open
    :class:`~eliot_lo.odometry.recording.Recording` to log the run into.
    """

    def __init__(
        self,
        dataset: Dataset | Any,
        estimator: Estimator,
        out_dir: str | Path | None = None,
        *,
        frames: range | None = None,
        max_frames: int | None = None,
        max_skipped: float = DEFAULT_MAX_SKIPPED,
        batch_size: int | None = None,
        progress: bool = True,
        plots: bool = True,
        run_config: dict[str, Any] | None = None,
        console: Any = None,
        overwrite: bool = False,
        map: MapSettings | None = None,
        recording: Recording | None = None,
    ):
        self.dataset = dataset = as_dataset(dataset)
        self.estimator = estimator
        self.out_dir = None if out_dir is None else check_output_dir(out_dir, "results folder", overwrite=overwrite)
        self.overwrite = overwrite
        where = self._where()
        total = len(dataset)
        if total == 0:
            raise EliotError("the dataset has no frames", path=where)
        frames = range(total) if frames is None else frames
        if frames.step != 1 or len(frames) == 0 or frames.start < 0 or frames.stop > total:
            raise EliotError(f"frames {frames.start}:{frames.stop} are not a range within the dataset's 0:{total}", path=where)
        self.start = frames.start
        n = len(frames)
        if max_frames is not None:
            if max_frames < 1:
                raise EliotError(f"max_frames must be >= 1, got {max_frames}")
            n = min(n, int(max_frames))
        if n < 2:
            what = "1 scan" if total == 1 else f"only 1 of its {total} frames selected"
            raise EliotError(f"{what}: odometry needs at least 2 scans", path=where)
        if not 0.0 <= float(max_skipped) <= 1.0:
            raise EliotError(f"max_skipped must be a share between 0 and 1, got {max_skipped}")
        self.max_skipped = float(max_skipped)
        self.num_frames = n
        self.batch_size = int(estimator.batch_size if batch_size is None else batch_size)
        if self.batch_size < 1:
            raise EliotError(f"batch_size must be >= 1, got {self.batch_size}")
        self.progress = progress
        self.plots = plots
        self.run_config = dict(run_config or {})
        self._console = console
        self.map_settings = map
        self.recording = recording

    # ------------------------------------------------------------------ reading

    def _where(self, k: int | None = None) -> Path | None:
        """The file of dataset frame ``k`` where it has one, else the dataset's path."""
        return location(self.dataset, k)

    def _frames(self) -> slice:
        return slice(self.start, self.start + self.num_frames)

    def _timestamps(self) -> np.ndarray:
        t = np.asarray(self.dataset.timestamps, dtype=np.float64).reshape(-1)
        if len(t) < self.start + self.num_frames:
            raise EliotError(f"{len(t)} timestamps for {self.start + self.num_frames} frames", path=self._where())
        return t[self._frames()]

    def _read(self, i: int, messages: dict[int, str], times: bool = False) -> Any:
        """Scan ``i`` of the run (dataset frame ``start + i``) as the dataset gives it (the
        estimator validates it, :func:`~eliot_lo.odometry.base.as_scan`), or ``None`` when
        it cannot be read (why: in ``messages``); ``times``: ``(scan, per-point times or
        None)`` (the dataset's ``scan_with_times``, for deskew)."""
        k = self.start + i
        try:
            if not times:
                return self.dataset[k]
            reader = getattr(self.dataset, "scan_with_times", None)
            return reader(k) if reader is not None else (self.dataset[k], None)
        except (EliotError, OSError) as exc:
            self._skipped(i, exc, messages)
            return None

    def _skipped(self, i: int, exc: Exception, messages: dict[int, str]) -> None:
        """Record and report why frame ``i`` of the run is skipped (naming its file and,
        for what the estimator refused, the frame)."""
        if isinstance(exc, EliotError) and exc.path is None:
            k = self.start + i
            exc = EliotError(f"frame {k}: {exc.reason}", path=self._where(k))
        messages[i] = str(exc)
        self._report(i, messages[i])

    def _check_skipped(self, messages: dict[int, str]) -> None:
        """Give up as soon as more than ``max_skipped`` of the frames are skipped."""
        n, bad = self.num_frames, len(messages)
        if bad > self.max_skipped * n:
            first = messages[min(messages)]
            raise EliotError(
                f"{bad} of {n} frames could not be used (more than {self.max_skipped:.0%}; "
                f"--max-skipped), e.g. {first}",
                path=self._where(),
            )

    def _report(self, i: int, msg: str) -> None:
        from rich.markup import escape

        console = self._get_console()
        console.print(
            f"[yellow]warning:[/] frame {self.start + i} skipped (pose carried forward): {escape(msg)}",
            markup=True, highlight=False, soft_wrap=True,
        )

    def _get_console(self):
        if self._console is None:
            from rich.console import Console

            self._console = Console(stderr=True)
        return self._console

    # ------------------------------------------------------------------ run

    def run(self) -> OdometryResult:
        """Register every frame, evaluate, write the results folder; returns the result."""
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        est = self.estimator
        est.reset()
        est.expect_intensity_scale(self.dataset.intensity_scale)
        n = self.num_frames
        time_ms = np.zeros(n)
        messages: dict[int, str] = {}
        failed = np.zeros(n, dtype=bool)
        step = self.batch_size if est.batched else 1
        # timestamps of datasets that learn them while reading (bags) are read at the end
        stamps_before = self._timestamps()
        progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[hz]}"), TimeElapsedColumn(),
            console=self._get_console(), disable=not self.progress, transient=False,
            auto_refresh=False,  # drawn between frames below: rich's refresh thread holds the
        )  # GIL while it draws, which cost ~10 ms of a 40 ms ELiOT frame when it ran meanwhile
        total_ms = 0.0
        drawn = 0.0
        poses = np.zeros((n, 4, 4))
        skipped = np.zeros(n, dtype=bool)
        vmap = None if self.map_settings is None else VoxelMap(self.map_settings)
        log = None if self.recording is None else self.recording.start_run(
            method=est.name, sequence=str(self.dataset.sequence_id), first_frame=self.start,
            timestamps=stamps_before, gt_poses=self._gt(),
        )
        with progress:
            task = progress.add_task(est.name, total=n, hz="")
            for i in range(0, n, step):
                ids = range(i, min(n, i + step))
                read = [self._read(k, messages, times=est.deskew) for k in ids]
                frames = [r[0] if est.deskew and r is not None else r for r in read]
                point_times = [r[1] if est.deskew and r is not None else None for r in read]
                t0 = time.perf_counter()
                outcomes = est.register_many(frames, [float(stamps_before[k]) for k in ids], point_times)
                dt = (time.perf_counter() - t0) * 1000.0
                for k, outcome in zip(ids, outcomes):  # each frame recorded from its outcome
                    time_ms[k] = dt / len(ids)
                    poses[k] = outcome.pose
                    failed[k] = outcome.status == "failed"
                    skipped[k] = outcome.status == "skipped"
                    if outcome.error is not None:
                        self._skipped(k, outcome.error, messages)
                total_ms += dt
                for k, scan, outcome in zip(ids, frames, outcomes):  # untimed: the map, the recording
                    if vmap is not None and outcome.status == "ok" and scan is not None:
                        vmap.add(scan, outcome.pose)
                    if log is not None:
                        log.frame(k, scan, outcome.pose, outcome.status)
                self._check_skipped(messages)
                done = [k for k in range(ids.stop) if k not in messages]
                hz = 1000.0 * len(done) / total_ms if total_ms > 0 and done else float("nan")
                progress.update(task, advance=len(ids), hz=f"{hz:6.1f} Hz" if np.isfinite(hz) else "")
                if time.perf_counter() - drawn > PROGRESS_PERIOD or ids.stop == n:
                    progress.refresh()
                    drawn = time.perf_counter()
        registered = ~skipped & ~failed
        if registered.sum() < 2:  # the first registered frame only starts the trajectory
            raise EliotError(
                f"no pair of frames could be registered ({int(skipped.sum())} of {n} frames skipped, "
                f"{int(failed.sum())} registrations failed)",
                path=self._where(),
            )
        for k in np.flatnonzero(failed):
            messages.setdefault(int(k), "registration failed; the constant-velocity guess was kept")
        result = OdometryResult(
            poses=poses, timestamps=self._timestamps(), time_ms=time_ms, skipped=skipped,
            messages=messages, failed=failed, out_dir=self.out_dir, first_frame=self.start,
            method=est.name, sequence=str(self.dataset.sequence_id),
            T_cam0_lidar=self.dataset.T_cam0_lidar, gt_poses=self._gt(),
        )
        if vmap is not None:
            result.map_points, result.map_summary = vmap.points(), vmap.summary()
        if result.gt_poses is not None:
            from eliot_lo.io.kitti import kitti_evaluate_lidar

            sid = result.sequence or "seq"
            result.report = kitti_evaluate_lidar({sid: (result.gt_poses, poses, result.T_cam0_lidar)}, align="se3")
        result.metrics = run_metrics(result, batch_size=self.batch_size)
        if self.out_dir is not None:
            result.config = run_config(
                result, method=self.estimator.config(), dataset=self.dataset, extra=self.run_config,
                pipeline={"first_frame": self.start, "max_frames": self.num_frames, "batch_size": self.batch_size,
                          "max_skipped": self.max_skipped,
                          "map": None if self.map_settings is None else self.map_settings.model_dump()},
            )
            write_results(result, self.out_dir, overwrite=self.overwrite, plots=self.plots)
        return result

    # ------------------------------------------------------------------ outputs

    def _gt(self) -> np.ndarray | None:
        gt = self.dataset.gt_poses
        if gt is None:
            return None
        gt = np.asarray(gt, dtype=np.float64)
        return gt[self._frames()] if len(gt) >= self.start + self.num_frames else None
