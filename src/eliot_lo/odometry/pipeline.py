"""``OdometryPipeline(dataset, estimator, out_dir).run()``: any dataset, any method, one
results folder (after KISS-ICP's ``OdometryPipeline``).

Dataset contract (duck-typed; :class:`~eliot_lo.io.kitti.KittiSequence`,
:class:`~eliot_lo.io.scans.ScanFolder` and :class:`~eliot_lo.io.rosbag.RosbagDataset`
implement it): ``len(ds)``, ``ds[i] -> (N, 4) float32``, and optionally ``timestamps``
(seconds, one per scan), ``gt_poses`` (``T_world_lidar`` ``(N, 4, 4)`` or ``None``),
``calib`` (with ``Tr`` = ``T_cam0_velo``, or ``None``) and ``sequence_id``.

A frame that cannot be read (the reader raises :class:`~eliot_lo.errors.EliotError` or
``OSError``), that is not a plausible scan (:func:`~eliot_lo.odometry.base.as_scan`:
coordinates beyond :data:`~eliot_lo.odometry.base.MAX_COORDINATE`, too few points) or that
the method rejects is reported naming its file, skipped, and its pose carried forward by
constant velocity (:meth:`Estimator.skip_frame`); it is flagged ``skipped`` in
``frames.csv`` and listed in ``metrics.json``. A registration that the method itself gave
up on (small_gicp: too few inliers, a divergence; the constant-velocity guess is kept) is
flagged ``failed``.

Hopeless input is an error (:class:`~eliot_lo.errors.EliotError`, nothing written): fewer
than 2 frames, more than ``max_skipped`` (default 50 %) of the frames skipped (the run stops
as soon as that share is passed), or not one pair of frames registered.

The results folder (frames: ``T_world_lidar`` is the LiDAR frame of the first scan; the
camera frame is KITTI's left grey camera, ``P = Tr T_world_lidar inv(Tr)``; the same data
gives the same files however it is addressed: a KITTI root with ``--sequence``, the sequence
folder or its ``velodyne/`` folder)::

    poses_kitti.txt   KITTI poses text: camera frame when a calibration (calib.txt) is known,
                      the devkit's file; else the LiDAR frame. config.yaml ``output_frames``
                      says which
    poses_tum.txt     TUM text (timestamp tx ty tz qx qy qz qw), always the LiDAR frame
    poses.npy         (N, 4, 4) float64 T_world_lidar, always the LiDAR frame
    config.yaml       method settings, dataset (with the frame range), pipeline settings,
                      output_frames, package versions
    frames.csv        frame (index in the dataset), timestamp, time_ms (registration only, I/O
                      excluded), status (ok, skipped, failed), message
    metrics.json      timing (ms/frame, Hz) and, with ground truth, the KITTI metric (t_rel,
                      r_rel, ATE after SE(3) alignment, RPE) from eliot_lo.core.metrics, in the
                      devkit's frame
    trajectory.png    top view, estimate vs ground truth (with ground truth; the estimate, which
                      starts at the identity, is drawn from the ground truth's first pose)
    errors.png        the devkit's error curves (when the path has >= 100 m segments)

The folder is written into a temporary sibling (``.NAME.tmp-*``) and renamed into place at
the end, so a failed run leaves nothing half-written and a replaced folder keeps no stale
file of an earlier run. An existing non-empty folder is refused unless ``overwrite``.
"""

from __future__ import annotations

import csv
import io
import json
import platform
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from eliot_lo.core.geometry import inverse
from eliot_lo.errors import EliotError
from eliot_lo.io.atomic import make_temp_dir, replace_dir
from eliot_lo.odometry.base import Estimator, as_scan

__all__ = [
    "DEFAULT_MAX_SKIPPED",
    "OdometryPipeline",
    "OdometryResult",
    "check_results_dir",
    "evaluate_poses",
    "open_dataset",
    "output_frames",
]

#: default largest share of skipped frames before a run is given up as hopeless
DEFAULT_MAX_SKIPPED = 0.5


@dataclass
class OdometryResult:
    """What :meth:`OdometryPipeline.run` returns."""

    poses: np.ndarray  # (N, 4, 4) T_world_lidar
    timestamps: np.ndarray  # (N,) s
    time_ms: np.ndarray  # (N,) registration time per frame
    skipped: np.ndarray  # (N,) bool
    messages: dict[int, str] = field(default_factory=dict)  # run index -> why skipped / failed
    failed: np.ndarray | None = None  # (N,) bool: the method gave up, its guess was kept
    metrics: dict[str, Any] = field(default_factory=dict)
    out_dir: Path | None = None

    @property
    def ms_per_frame(self) -> float:
        ok = ~self.skipped
        return float(np.mean(self.time_ms[ok])) if ok.any() else float("nan")

    @property
    def hz(self) -> float:
        ms = self.ms_per_frame
        return 1000.0 / ms if ms > 0 else float("nan")


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("eliot-lo", "numpy", "torch", "small-gicp", "kiss-icp", "rosbags"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def evaluate_poses(
    gt_lidar: np.ndarray, est_lidar: np.ndarray, calib: Any = None, sequence_id: str = "seq"
) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """KITTI metric of a LiDAR-frame estimate, in the devkit's frame (camera when ``calib``).

    Returns ``(report dict, gt, est)`` with the poses the metric saw.
    """
    from eliot_lo.core.metrics import kitti_evaluate
    from eliot_lo.io.kitti import lidar_to_camera

    gt, est = np.asarray(gt_lidar), np.asarray(est_lidar)
    if calib is not None:
        gt, est = lidar_to_camera(gt, calib.Tr), lidar_to_camera(est, calib.Tr)
    report = kitti_evaluate({str(sequence_id): (gt, est)}, align="se3")
    return report.to_dict(), gt, est


def output_frames(calib: Any) -> dict[str, str]:
    """The frame of each pose file of a results folder (``config.yaml`` ``output_frames``)."""
    kitti = "camera (KITTI cam0: Tr @ T_world_lidar @ inv(Tr))" if calib is not None else "lidar (T_world_lidar)"
    return {"poses_kitti.txt": kitti, "poses_tum.txt": "lidar (T_world_lidar)", "poses.npy": "lidar (T_world_lidar)"}


def check_results_dir(path: str | Path, *, overwrite: bool = False) -> Path:
    """Raise :class:`EliotError` unless ``path`` can become a results folder: it must not
    be a file, and an existing non-empty folder needs ``overwrite`` (it is then replaced)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise EliotError("results folder: exists and is not a folder", path=path)
    if path.is_dir() and not overwrite and any(path.iterdir()):
        raise EliotError("results folder is not empty; pass overwrite=True (--overwrite) to replace it", path=path)
    return path


class OdometryPipeline:
    """Run ``estimator`` over ``dataset`` and write the results folder to ``out_dir``.

    ``start``: first frame (index in the dataset); ``max_frames``: that many frames from
    ``start`` at most. ``max_skipped``: the largest share of skipped frames (0..1) before the
    run is given up as hopeless. ``batch_size > 1`` uses the estimator's offline
    batched mode (``register_batch``, ELiOT) when it has one; ``None`` takes the
    estimator's own ``batch_size`` setting. ``progress``: a rich progress bar
    with the running rate in Hz. ``plots``: write PNG figures when ground truth exists.
    ``run_config``: extra entries for ``config.yaml`` (e.g. the command line).
    ``overwrite``: replace a non-empty ``out_dir`` (refused here, before any work, without).
    """

    def __init__(
        self,
        dataset: Any,
        estimator: Estimator,
        out_dir: str | Path | None = None,
        *,
        start: int = 0,
        max_frames: int | None = None,
        max_skipped: float = DEFAULT_MAX_SKIPPED,
        batch_size: int | None = None,
        progress: bool = True,
        plots: bool = True,
        run_config: dict[str, Any] | None = None,
        console: Any = None,
        overwrite: bool = False,
    ):
        self.dataset = dataset
        self.estimator = estimator
        self.out_dir = None if out_dir is None else check_results_dir(out_dir, overwrite=overwrite)
        self.overwrite = overwrite
        where = self._where()
        total = len(dataset)
        if total == 0:
            raise EliotError("the dataset has no frames", path=where)
        if not 0 <= int(start) < total:
            raise EliotError(f"first frame {start} is out of range: the dataset has frames 0..{total - 1}", path=where)
        self.start = int(start)
        n = total - self.start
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
        if batch_size is None:  # the estimator's own setting (ELiOT's batch_size), else 1
            cfg = getattr(estimator, "cfg", None)
            batch_size = getattr(cfg, "batch_size", 1) if hasattr(estimator, "register_batch") else 1
        self.batch_size = int(batch_size)
        if self.batch_size < 1:
            raise EliotError(f"batch_size must be >= 1, got {batch_size}")
        self.progress = progress
        self.plots = plots
        self.run_config = dict(run_config or {})
        self._console = console

    # ------------------------------------------------------------------ reading

    def _where(self) -> Path | None:
        """The dataset's folder or file, for messages."""
        where = getattr(self.dataset, "path", None)
        return None if where is None else Path(where)

    def _scan_file(self, k: int) -> Path | None:
        """The file of dataset frame ``k`` (KITTI, scan folders), else the dataset (bags)."""
        scan_path = getattr(self.dataset, "scan_path", None)
        if scan_path is not None:
            try:
                return Path(scan_path(k))
            except (IndexError, OSError, EliotError):  # pragma: no cover - defensive
                pass
        return self._where()

    def _frames(self) -> slice:
        return slice(self.start, self.start + self.num_frames)

    def _timestamps(self) -> np.ndarray:
        t = getattr(self.dataset, "timestamps", None)
        if t is None:
            return np.arange(self.start, self.start + self.num_frames, dtype=np.float64) * 0.1
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        if len(t) < self.start + self.num_frames:
            raise EliotError(f"{len(t)} timestamps for {self.start + self.num_frames} frames", path=self._where())
        return t[self._frames()]

    def _read(self, i: int) -> tuple[np.ndarray | None, str]:
        """Scan ``i`` of the run (dataset frame ``start + i``), or ``None`` and why not."""
        k = self.start + i
        try:
            pts = as_scan(self.dataset[k], min_points=self.estimator.min_points, what=f"frame {k}")
        except EliotError as exc:
            return None, str(exc if exc.path is not None else EliotError(exc.reason, path=self._scan_file(k)))
        except OSError as exc:
            return None, str(exc)
        return pts, ""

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
        n = self.num_frames
        time_ms = np.zeros(n)
        messages: dict[int, str] = {}
        failed = np.zeros(n, dtype=bool)
        batched = self.batch_size > 1 and hasattr(est, "register_batch")
        # timestamps of datasets that learn them while reading (bags) are read at the end
        stamps_before = self._timestamps()
        progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[hz]}"), TimeElapsedColumn(),
            console=self._get_console(), disable=not self.progress, transient=False,
        )
        total_ms = 0.0
        with progress:
            task = progress.add_task(est.name, total=n, hz="")
            i = 0
            while i < n:
                stop = min(n, i + (self.batch_size if batched else 1))
                frames, ids = [], list(range(i, stop))
                for k in ids:
                    pts, msg = self._read(k)
                    if pts is None:
                        messages[k] = msg
                        self._report(k, msg)
                    frames.append(pts)
                t0 = time.perf_counter()
                if batched:
                    est.register_batch(frames, [float(stamps_before[k]) for k in ids])
                else:
                    k, pts = ids[0], frames[0]
                    if pts is None:
                        est.skip_frame(float(stamps_before[k]))
                    else:
                        try:
                            est.register_frame(pts, float(stamps_before[k]))
                            failed[k] = _gave_up(est)
                        except EliotError as exc:
                            msg = str(exc if exc.path is not None else EliotError(exc.reason, path=self._scan_file(self.start + k)))
                            messages[k] = msg
                            self._report(k, msg)
                            est.skip_frame(float(stamps_before[k]))
                dt = (time.perf_counter() - t0) * 1000.0
                for k in ids:
                    time_ms[k] = dt / len(ids)
                total_ms += dt
                self._check_skipped(messages)
                i = stop
                done = [k for k in range(stop) if k not in messages]
                hz = 1000.0 * len(done) / total_ms if total_ms > 0 and done else float("nan")
                progress.update(task, advance=len(ids), hz=f"{hz:6.1f} Hz" if np.isfinite(hz) else "")
        poses = np.stack(est.poses)
        skipped = np.array(est.skipped, dtype=bool)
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
            messages=messages, failed=failed, out_dir=self.out_dir,
        )
        result.metrics = self._metrics(result)
        if self.out_dir is not None:
            self._write(result)
        return result

    # ------------------------------------------------------------------ outputs

    def _gt(self) -> np.ndarray | None:
        gt = getattr(self.dataset, "gt_poses", None)
        if gt is None:
            return None
        gt = np.asarray(gt, dtype=np.float64)
        return gt[self._frames()] if len(gt) >= self.start + self.num_frames else None

    def _metrics(self, result: OdometryResult) -> dict[str, Any]:
        metrics: dict[str, Any] = {
            "method": self.estimator.name,
            "frames": int(len(result.poses)),
            "first_frame": self.start,
            "skipped_frames": [self.start + int(k) for k in np.flatnonzero(result.skipped)],
            "failed_frames": [self.start + int(k) for k in np.flatnonzero(_failed(result))],
            "timing": {
                "ms_per_frame": result.ms_per_frame,
                "hz": result.hz,
                "total_s": float(result.time_ms.sum() / 1000.0),
                "batch_size": self.batch_size,
            },
        }
        gt = self._gt()
        if gt is not None:
            sid = str(getattr(self.dataset, "sequence_id", "seq"))
            report, _, _ = evaluate_poses(gt, result.poses, getattr(self.dataset, "calib", None), sid)
            seq = report["sequences"][sid]
            metrics["kitti"] = report
            metrics["summary"] = {
                "t_rel": seq.get("t_rel"),
                "r_rel": seq.get("r_rel"),
                "segments": seq.get("segments", seq.get("num_segments")),
                "ate_rmse": seq.get("ate_rmse"),
                "ate_align": "se3",
                "rpe_trans_rmse": (seq.get("rpe") or {}).get("trans_rmse"),
                "rpe_rot_rmse": (seq.get("rpe") or {}).get("rot_rmse"),
                "frame": "camera" if getattr(self.dataset, "calib", None) is not None else "lidar",
            }
        return _jsonable(metrics)

    def _write(self, result: OdometryResult) -> None:
        dest = check_results_dir(self.out_dir, overwrite=self.overwrite)  # again: it may have changed
        dest.parent.mkdir(parents=True, exist_ok=True)
        out = make_temp_dir(dest.parent, f".{dest.name}.tmp-", dest=dest)
        try:
            self._write_into(out, result)
            replace_dir(out, dest)
        finally:
            shutil.rmtree(out, ignore_errors=True)

    def _write_into(self, out: Path, result: OdometryResult) -> None:
        from eliot_lo.io.kitti import atomic_write_bytes, atomic_write_text, write_poses, write_poses_camera_frame
        from eliot_lo.io.tum import write_tum

        calib = getattr(self.dataset, "calib", None)
        if calib is not None:
            write_poses_camera_frame(out / "poses_kitti.txt", result.poses, calib)
        else:
            write_poses(out / "poses_kitti.txt", result.poses)
        write_tum(out / "poses_tum.txt", result.timestamps, result.poses)
        buf = io.BytesIO()
        np.save(buf, result.poses)
        atomic_write_bytes(out / "poses.npy", buf.getvalue())
        config = {
            "method": self.estimator.config(),
            "dataset": {
                "type": type(self.dataset).__name__,
                "path": str(getattr(self.dataset, "path", getattr(self.dataset, "root", ""))),
                "sequence": str(getattr(self.dataset, "sequence_id", "")),
                "first_frame": self.start,
                "frames": self.num_frames,
                "has_ground_truth": self._gt() is not None,
            },
            "pipeline": {
                "first_frame": self.start, "max_frames": self.num_frames, "batch_size": self.batch_size,
                "max_skipped": self.max_skipped,
            },
            "poses_kitti_frame": "camera" if calib is not None else "lidar",
            "output_frames": output_frames(calib),
            "versions": _versions(),
            **self.run_config,
        }
        atomic_write_text(out / "config.yaml", yaml.safe_dump(_jsonable(config), sort_keys=False))
        text = io.StringIO()
        w = csv.writer(text, lineterminator="\n")
        w.writerow(["frame", "timestamp", "time_ms", "status", "message"])
        failed = _failed(result)
        for k in range(len(result.poses)):
            status = "skipped" if result.skipped[k] else "failed" if failed[k] else "ok"
            w.writerow([self.start + k, f"{result.timestamps[k]:.9f}", f"{result.time_ms[k]:.3f}", status,
                        result.messages.get(k, "")])
        atomic_write_text(out / "frames.csv", text.getvalue())
        atomic_write_text(out / "metrics.json", json.dumps(result.metrics, indent=2) + "\n")
        gt = self._gt()
        if self.plots and gt is not None:
            self._plots(out, result, gt, calib)

    def _plots(self, out: Path, result: OdometryResult, gt: np.ndarray, calib: Any) -> None:
        from eliot_lo.core.metrics import kitti_sequence_errors
        from eliot_lo.plots import plot_error_curves, plot_trajectory

        _, gt_eval, est_eval = evaluate_poses(gt, result.poses, calib)
        # the estimate starts at the identity; drawn from the ground truth's first pose
        est_eval = gt_eval[0] @ inverse(est_eval[0]) @ est_eval
        plane = "xz" if calib is not None else "xy"
        name = self.estimator.name
        seq = str(getattr(self.dataset, "sequence_id", ""))
        plot_trajectory(gt_eval, {name: est_eval}, out / "trajectory.png", plane=plane,
                        title=f"{name} {seq}".strip())
        errs = kitti_sequence_errors(gt_eval, est_eval)
        if errs.num_segments > 0:
            plot_error_curves({name: errs}, out / "errors.png", title=f"{name} {seq}".strip())


def _gave_up(est: Estimator) -> bool:
    """Whether the method gave up on the frame it just registered (kept its guess)."""
    info = getattr(est, "last_result", None)
    return bool(isinstance(info, dict) and info.get("failed"))


def _failed(result: OdometryResult) -> np.ndarray:
    return result.failed if result.failed is not None else np.zeros(len(result.poses), dtype=bool)


def open_dataset(data: str | Path, *, sequence: str | None = None, topic: str | None = None) -> Any:
    """Open ``data`` as an odometry dataset, by what it is:

    * a KITTI odometry root (has ``sequences/``) with ``sequence`` -> :class:`KittiSequence`;
      a sequence folder ``ROOT/sequences/XX`` (has ``velodyne/``) and its ``velodyne/``
      folder work without ``sequence`` and give the same dataset (calibration, ground truth);
    * a ``.bag`` file or a ROS 2 bag folder (``metadata.yaml``) -> :class:`RosbagDataset`
      (``topic``: the PointCloud2 topic, default the only one);
    * a folder of ``.bin`` / ``.pcd`` / ``.ply`` scans -> :class:`ScanFolder`.
    """
    from eliot_lo.io.kitti import KittiSequence

    path = Path(data)
    if not path.exists():
        raise EliotError("data not found", path=path)
    if path.is_dir() and (path / "sequences").is_dir():
        if sequence is None:
            from eliot_lo.io.kitti import list_sequences

            raise EliotError(
                f"a KITTI root needs --sequence (has: {', '.join(list_sequences(path)) or 'none'})", path=path
            )
        return KittiSequence(path, sequence)
    if path.is_dir() and (path / "velodyne").is_dir() and path.parent.name == "sequences":
        return KittiSequence(path.parent.parent, sequence or path.name)
    if path.is_dir() and path.name == "velodyne" and path.parent.parent.name == "sequences":
        return KittiSequence(path.parent.parent.parent, sequence or path.parent.name)
    if (path.is_file() and path.suffix in (".bag", ".db3", ".mcap")) or (path.is_dir() and (path / "metadata.yaml").is_file()):
        from eliot_lo.io.rosbag import RosbagDataset

        return RosbagDataset(path, topic)
    if path.is_dir():
        from eliot_lo.io.scans import ScanFolder

        return ScanFolder(path)
    raise EliotError("not a KITTI root, scan folder or bag (.bag file or ROS 2 bag folder)", path=path)
