"""The results folder of one odometry run, both ways: its layout, :func:`write_results`
and the typed reader :func:`read_results`.

:class:`~eliot_lo.odometry.pipeline.OdometryPipeline` produces the :class:`OdometryResult`;
this module decides what its files hold (:func:`run_metrics` for ``metrics.json``,
:func:`run_config` for ``config.yaml``), writes them, and reads a folder back
(:class:`ResultsFolder`, what ``eliot evaluate`` scores). Frames: ``T_world_lidar`` is the LiDAR frame of the first scan; the
camera frame is KITTI's left grey camera, ``P = Tr T_world_lidar inv(Tr)``; the same data
gives the same files however it is addressed: a KITTI root with ``--sequence``, the sequence
folder or its ``velodyne/`` folder)::

    poses_kitti.txt   KITTI poses text: camera frame when a calibration (calib.txt) is known,
                      the devkit's file; else the LiDAR frame. config.yaml ``output_frames``
                      says which
    poses_tum.txt     TUM text (timestamp tx ty tz qx qy qz qw), always the LiDAR frame
    poses.npy         (N, 4, 4) float64 T_world_lidar, always the LiDAR frame
    gt_kitti.txt      with ground truth: the ground truth of the run's own frames, in the
    gt_tum.txt        frame of poses_kitti.txt / poses_tum.txt and, like the estimate, from
                      the run's first frame (its pose is the identity), so that
                      ``evo_ape kitti gt_kitti.txt poses_kitti.txt`` (``evo_ape tum
                      gt_tum.txt poses_tum.txt``) compares the same frames in one command
    map.ply           with a map (--save-map): the registered scans placed by the estimated
                      poses in the world frame of poses.npy, voxel-downsampled (binary PLY,
                      x y z intensity float32; :mod:`eliot_lo.mapping`)
    config.yaml       method settings, dataset (with the frame range), pipeline settings,
                      output_frames, package versions
    frames.csv        frame (index in the dataset), timestamp, time_ms (registration only, I/O
                      excluded), status (ok, skipped, failed), message
    metrics.json      timing (ms/frame, Hz) and, with ground truth, the KITTI metric (t_rel,
                      r_rel, ATE after SE(3) alignment, RPE) from eliot_lo.core.metrics, in the
                      devkit's frame; with a map, its points and final voxel size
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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from eliot_lo.core.geometry import inverse
from eliot_lo.errors import EliotError
from eliot_lo.io.atomic import atomic_write_bytes, atomic_write_text, make_temp_dir, remove_stale, replace_dir

__all__ = [
    "OdometryResult",
    "ResultsFolder",
    "RunConfig",
    "output_frames",
    "read_results",
    "read_run_config",
    "run_config",
    "run_metrics",
    "write_results",
]


@dataclass
class OdometryResult:
    """What :meth:`OdometryPipeline.run` returns: the run's poses, per-frame flags and
    timings, its metric, and what :func:`write_results` needs to write its folder."""

    poses: np.ndarray  # (N, 4, 4) T_world_lidar
    timestamps: np.ndarray  # (N,) s
    time_ms: np.ndarray  # (N,) registration time per frame
    skipped: np.ndarray  # (N,) bool
    messages: dict[int, str] = field(default_factory=dict)  # run index -> why skipped / failed
    failed: np.ndarray | None = None  # (N,) bool: the method gave up, its guess was kept
    metrics: dict[str, Any] = field(default_factory=dict)  # metrics.json
    out_dir: Path | None = None
    first_frame: int = 0  # dataset index of the run's first frame
    method: str = ""  # the estimator's name
    sequence: str = ""  # the dataset's sequence id ("" when it has none)
    T_cam0_lidar: np.ndarray | None = None  # the dataset's map to the devkit's camera frame (Tr), or None
    gt_poses: np.ndarray | None = None  # (N, 4, 4) ground truth T_world_lidar of the run's frames
    report: Any = None  # the KITTI metric (eliot_lo.core.metrics.KittiReport) with ground truth
    config: dict[str, Any] = field(default_factory=dict)  # config.yaml
    map_points: np.ndarray | None = None  # (M, 4) float32 the run's map (map.ply), or None
    map_summary: dict[str, Any] | None = None  # the map's points and voxel size (metrics.json)

    @property
    def ms_per_frame(self) -> float:
        ok = ~self.skipped
        return float(np.mean(self.time_ms[ok])) if ok.any() else float("nan")

    @property
    def hz(self) -> float:
        ms = self.ms_per_frame
        return 1000.0 / ms if ms > 0 else float("nan")

    @property
    def failed_flags(self) -> np.ndarray:
        """:attr:`failed`, all ``False`` when not set."""
        return self.failed if self.failed is not None else np.zeros(len(self.poses), dtype=bool)

    @property
    def kitti_frame(self) -> str:
        """The frame of ``poses_kitti.txt`` and of the metric: ``camera`` with a calibration."""
        return "camera" if self.T_cam0_lidar is not None else "lidar"

    @property
    def gt_from_first(self) -> np.ndarray | None:
        """The ground truth ``T_world_lidar`` of the run's frames from its first frame (the
        identity there, as the estimate): what ``gt_kitti.txt`` / ``gt_tum.txt`` hold."""
        return None if self.gt_poses is None else inverse(self.gt_poses[0]) @ self.gt_poses


def versions() -> dict[str, str]:
    """Python's and the relevant packages' versions (recorded with every result)."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("eliot-lo", "numpy", "torch", "small-gicp", "kiss-icp", "rosbags"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def jsonable(obj: Any) -> Any:
    """``obj`` with paths, numpy scalars / arrays and non-finite floats made JSON / YAML-safe."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def output_frames(T_cam0_lidar: Any, *, ground_truth: bool = False, map: bool = False) -> dict[str, str]:
    """The frame of each pose file of a results folder (``config.yaml`` ``output_frames``);
    ``ground_truth`` / ``map``: the folder has ``gt_*.txt`` / ``map.ply``."""
    kitti = "camera (KITTI cam0: Tr @ T_world_lidar @ inv(Tr))" if T_cam0_lidar is not None else "lidar (T_world_lidar)"
    lidar = "lidar (T_world_lidar)"
    out = {"poses_kitti.txt": kitti, "poses_tum.txt": lidar, "poses.npy": lidar}
    if ground_truth:
        first = ", from the run's first frame"
        out |= {"gt_kitti.txt": kitti + first, "gt_tum.txt": lidar + first}
    if map:
        out["map.ply"] = "lidar (points in the world frame of poses.npy)"
    return out


@dataclass(frozen=True)
class RunConfig:
    """A results folder's ``config.yaml`` read back: what ran, on which frames."""

    method: str  # the estimator's name
    settings: dict[str, Any]  # its settings as recorded (the estimator's ``config()``)
    sequence: str  # the dataset's sequence id ("" when it has none)
    first_frame: int  # dataset index of the run's first frame
    poses_kitti_frame: str | None  # "camera" or "lidar": the frame of poses_kitti.txt


def read_run_config(data: Any, path: str | Path | None = None) -> RunConfig | None:
    """``data`` (a loaded ``config.yaml``) as a :class:`RunConfig`, or ``None`` when it is not
    a results folder's (it has no ``method`` section naming a method and no ``pipeline``
    section). :class:`EliotError` (naming ``path``) for a results config with a malformed entry."""
    if not isinstance(data, Mapping):
        return None
    method, dataset = data.get("method"), data.get("dataset")
    if not (isinstance(method, Mapping) and isinstance(method.get("method"), str) and "pipeline" in data):
        return None
    dataset = dataset if isinstance(dataset, Mapping) else {}
    first = dataset.get("first_frame", 0)
    frame = data.get("poses_kitti_frame")
    if not isinstance(first, int) or first < 0:
        raise EliotError(f"results config: dataset.first_frame must be a frame index, got {first!r}", path=path)
    return RunConfig(
        method=method["method"],
        settings={k: v for k, v in method.items() if k != "method"},
        sequence=str(dataset.get("sequence") or ""),
        first_frame=first,
        poses_kitti_frame=frame if isinstance(frame, str) else None,
    )


@dataclass(frozen=True)
class ResultsFolder:
    """A results folder read back by :func:`read_results`."""

    path: Path
    poses_kitti: Path  # poses_kitti.txt
    run: RunConfig | None  # config.yaml, None when the folder has none

    @property
    def sequence(self) -> str:
        """The run's sequence id, else the folder's name."""
        return (self.run.sequence if self.run is not None else "") or self.path.name

    @property
    def first_frame(self) -> int:
        return 0 if self.run is None else self.run.first_frame

    @property
    def kitti_frame(self) -> str | None:
        return None if self.run is None else self.run.poses_kitti_frame


def read_results(folder: str | Path) -> ResultsFolder | None:
    """The results folder ``folder`` (one with ``poses_kitti.txt``), else ``None``.
    :class:`EliotError` naming ``config.yaml`` when it is there but cannot be read."""
    folder = Path(folder)
    poses = folder / "poses_kitti.txt"
    if not poses.is_file():
        return None
    config = folder / "config.yaml"
    if not config.is_file():
        return ResultsFolder(folder, poses, None)
    try:
        data = yaml.safe_load(config.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        raise EliotError("results folder: config.yaml cannot be read", path=config) from None
    return ResultsFolder(folder, poses, read_run_config(data, path=config))


def run_metrics(result: OdometryResult, *, batch_size: int) -> dict[str, Any]:
    """``metrics.json`` of ``result``: timing, and the KITTI metric when there is ground truth."""
    first = result.first_frame
    metrics: dict[str, Any] = {
        "method": result.method,
        "frames": int(len(result.poses)),
        "first_frame": first,
        "skipped_frames": [first + int(k) for k in np.flatnonzero(result.skipped)],
        "failed_frames": [first + int(k) for k in np.flatnonzero(result.failed_flags)],
        "timing": {
            "ms_per_frame": result.ms_per_frame,
            "hz": result.hz,
            "total_s": float(result.time_ms.sum() / 1000.0),
            "batch_size": batch_size,
        },
    }
    if result.report is not None:
        report = result.report.to_dict()
        (seq,) = report["sequences"].values()
        metrics["kitti"] = report
        metrics["summary"] = {
            "t_rel": seq.get("t_rel"),
            "r_rel": seq.get("r_rel"),
            "segments": seq.get("segments", seq.get("num_segments")),
            "ate_rmse": seq.get("ate_rmse"),
            "ate_align": "se3",
            "rpe_trans_rmse": (seq.get("rpe") or {}).get("trans_rmse"),
            "rpe_rot_rmse": (seq.get("rpe") or {}).get("rot_rmse"),
            "frame": result.kitti_frame,
        }
    if result.map_summary is not None:
        metrics["map"] = result.map_summary
    return jsonable(metrics)


def run_config(
    result: OdometryResult, *, method: dict[str, Any], dataset: Any, pipeline: dict[str, Any], extra: dict[str, Any]
) -> dict[str, Any]:
    """``config.yaml`` of ``result``: what ran (``method``: the estimator's ``config()``), on
    what (``dataset``, the frame range), with which ``pipeline`` settings, plus ``extra``
    entries (e.g. the command line); read back by :func:`read_run_config`."""
    return {
        "method": method,
        "dataset": {
            "type": type(dataset).__name__,
            "path": "" if dataset.path is None else str(dataset.path),
            "sequence": result.sequence,
            "first_frame": result.first_frame,
            "frames": int(len(result.poses)),
            "has_ground_truth": result.gt_poses is not None,
        },
        "pipeline": pipeline,
        "poses_kitti_frame": result.kitti_frame,
        "output_frames": output_frames(
            result.T_cam0_lidar, ground_truth=result.gt_poses is not None, map=result.map_points is not None
        ),
        "versions": versions(),
        **extra,
    }


def write_results(result: OdometryResult, out_dir: str | Path, *, overwrite: bool = False, plots: bool = True) -> Path:
    """Write the results folder of ``result`` to ``out_dir`` (see the module docs; ``plots``:
    the PNG figures, when there is ground truth) -> ``out_dir``. The folder is checked by
    whoever chose it (:func:`eliot_lo.io.paths.check_output_dir`); the final rename refuses a
    folder that was filled meanwhile unless ``overwrite``."""
    dest = Path(out_dir)
    dest.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(dest)
    out = make_temp_dir(dest.parent, f".{dest.name}.tmp-", dest=dest)
    try:
        _write_into(out, result, plots=plots)
        replace_dir(out, dest, overwrite=overwrite)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    return dest


def _write_into(out: Path, result: OdometryResult, *, plots: bool) -> None:
    from eliot_lo.io.kitti import write_poses, write_poses_camera_frame
    from eliot_lo.io.tum import write_tum

    if result.T_cam0_lidar is not None:
        write_poses_camera_frame(out / "poses_kitti.txt", result.poses, result.T_cam0_lidar)
    else:
        write_poses(out / "poses_kitti.txt", result.poses)
    write_tum(out / "poses_tum.txt", result.timestamps, result.poses)
    gt = result.gt_from_first
    if gt is not None:  # the run's own frames, in the frames of the estimate's files
        if result.T_cam0_lidar is not None:
            write_poses_camera_frame(out / "gt_kitti.txt", gt, result.T_cam0_lidar)
        else:
            write_poses(out / "gt_kitti.txt", gt)
        write_tum(out / "gt_tum.txt", result.timestamps, gt)
    if result.map_points is not None:
        from eliot_lo.mapping import write_map

        write_map(out / "map.ply", result.map_points)
    buf = io.BytesIO()
    np.save(buf, result.poses)
    atomic_write_bytes(out / "poses.npy", buf.getvalue())
    atomic_write_text(out / "config.yaml", yaml.safe_dump(jsonable(result.config), sort_keys=False))
    text = io.StringIO()
    w = csv.writer(text, lineterminator="\n")
    w.writerow(["frame", "timestamp", "time_ms", "status", "message"])
    failed = result.failed_flags
    for k in range(len(result.poses)):
        status = "skipped" if result.skipped[k] else "failed" if failed[k] else "ok"
        w.writerow([result.first_frame + k, f"{result.timestamps[k]:.9f}", f"{result.time_ms[k]:.3f}", status,
                    result.messages.get(k, "")])
    atomic_write_text(out / "frames.csv", text.getvalue())
    atomic_write_text(out / "metrics.json", json.dumps(result.metrics, indent=2) + "\n")
    if plots and result.gt_poses is not None:
        _plots(out, result)


def _plots(out: Path, result: OdometryResult) -> None:
    from eliot_lo.io.kitti import devkit_frame
    from eliot_lo.plots import plot_error_curves, plot_trajectory

    gt_eval, est_eval = devkit_frame(result.gt_poses, result.T_cam0_lidar), devkit_frame(result.poses, result.T_cam0_lidar)
    # the estimate starts at the identity; drawn from the ground truth's first pose
    est_eval = gt_eval[0] @ inverse(est_eval[0]) @ est_eval
    plane = "xz" if result.T_cam0_lidar is not None else "xy"
    name, title = result.method, f"{result.method} {result.sequence}".strip()
    plot_trajectory(gt_eval, {name: est_eval}, out / "trajectory.png", plane=plane, title=title)
    (errs,) = (s.errors for s in result.report.sequences.values())  # the run's own metric
    if errs.num_segments > 0:
        plot_error_curves({name: errs}, out / "errors.png", title=title)
