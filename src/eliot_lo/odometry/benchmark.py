"""Every method on the same sequences, same machine, same metric: the paper's Table II.

:func:`run_benchmark` runs each method over each sequence of a KITTI-layout root with the
:class:`~eliot_lo.odometry.pipeline.OdometryPipeline` (so what runs is exactly what
``eliot odometry`` runs), takes each run's devkit metric (computed by the pipeline in the
devkit's camera frame, :func:`eliot_lo.io.kitti.kitti_evaluate_lidar`), pools the sequences'
segments like the devkit (:func:`eliot_lo.core.metrics.merge_reports`), and measures the
speed of each method in that run.

Table II of ELiOT lists, per method, ``t_rel`` (%) and ``r_rel`` (deg/100 m) of each test
sequence (07, 08, 09, 10) and their average. The average here is the devkit's pooled one
(``stats.txt``: the mean over all 100-800 m segments of all sequences, so longer sequences
weigh more); the plain mean of the per-sequence values is also stored in the JSON
(``mean_of_sequences``). Speed: ms per registered frame (registration only, scan reading
excluded) over all sequences, and its inverse in Hz. :meth:`BenchmarkReport.plot` draws
every method over each sequence (``eliot benchmark --plots``, ``eliot demo``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eliot_lo.errors import EliotError
from eliot_lo.odometry.registry import METHOD_TABLE, RunFlags, make_estimator, method_name, resolve_many

__all__ = ["BenchmarkReport", "run_benchmark", "parse_list"]


def parse_list(text: str | Sequence[str]) -> list[str]:
    """``"07,08, 09"`` -> ``["07", "08", "09"]`` (a list passes through); an item named
    twice is kept once, at its first place (``"gicp,gicp"`` runs GICP once)."""
    items = text.split(",") if isinstance(text, str) else list(text)
    return _unique(s.strip() for s in items if s.strip())


def _unique(items) -> list[str]:
    return list(dict.fromkeys(items))


def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


@dataclass
class BenchmarkReport:
    """Results of :func:`run_benchmark` (``to_dict`` for JSON, ``table`` for the terminal)."""

    sequences: list[str]
    methods: list[str]
    #: per method, per sequence: t_rel, r_rel, segments, ate_rmse, rpe, frames, ms_per_frame
    per_sequence: dict[str, dict[str, dict[str, Any]]]
    #: per method: pooled t_rel, r_rel, segments, mean_of_sequences, ms_per_frame, hz, frames
    summary: dict[str, dict[str, Any]]
    settings: dict[str, Any] = field(default_factory=dict)
    #: per method, per sequence: the run (:class:`~eliot_lo.odometry.results.OdometryResult`),
    #: and per method its devkit metric over all sequences; for :meth:`plot`, not in the JSON
    runs: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False)
    reports: dict[str, Any] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "layout": "ELiOT Table II: t_rel [%] / r_rel [deg/100 m] per sequence, pooled average, speed",
            "sequences": self.sequences,
            "methods": self.methods,
            "per_sequence": self.per_sequence,
            "summary": self.summary,
            "settings": self.settings,
        }

    def save_json(self, path: str | Path) -> Path:
        from eliot_lo.io.atomic import atomic_write_text
        from eliot_lo.odometry.results import jsonable

        return atomic_write_text(path, json.dumps(jsonable(self.to_dict()), indent=2) + "\n")

    def rows(self) -> tuple[list[str], list[list[str]]]:
        """Header and rows of Table II as text."""
        header = ["Method"]
        for s in self.sequences:
            header += [f"{s} t_rel", f"{s} r_rel"]
        # ATE (after SE(3) alignment, mean over sequences) is not in the paper's table; it is the
        # one accuracy figure that short runs (no 100 m segment) still have.
        header += ["Avg t_rel", "Avg r_rel", "ATE m", "ms/frame", "Hz"]
        rows = []
        for m in self.methods:
            row = [m]
            for s in self.sequences:
                r = self.per_sequence[m][s]
                row += [_fmt(r["t_rel"]), _fmt(r["r_rel"])]
            sm = self.summary[m]
            ate = [self.per_sequence[m][s]["ate_rmse"] for s in self.sequences]
            ate_mean = float(np.mean(ate)) if all(a is not None and np.isfinite(a) for a in ate) else None
            row += [_fmt(sm["t_rel"]), _fmt(sm["r_rel"]), _fmt(ate_mean, 3), _fmt(sm["ms_per_frame"], 1), _fmt(sm["hz"], 1)]
            rows.append(row)
        return header, rows

    def table(self, title: str | None = None):
        """A ``rich.table.Table`` in the layout of the paper's Table II."""
        from rich import box
        from rich.markup import escape
        from rich.table import Table

        header, rows = self.rows()
        title = title or "t_rel [%] / r_rel [deg/100 m] (KITTI devkit, pooled average), speed on this machine"
        t = Table(
            title=escape(title), box=box.SIMPLE_HEAD,
            caption="ATE: position RMSE after SE(3) alignment, mean over the sequences",
        )
        for k, h in enumerate(header):
            if k == 0:
                t.add_column(h, justify="left", no_wrap=True)
            else:
                t.add_column(h.replace(" ", "\n", 1), justify="right", no_wrap=True)
        for row in rows:
            t.add_row(*row)
        return t

    def plot(self, folder: str | Path) -> list[Path]:
        """The overlay figures of every method (:func:`eliot_lo.plots.plot_comparison`, the
        files of :func:`~eliot_lo.plots.comparison_files` of :attr:`sequences`) in ``folder``,
        in the devkit's frame (the camera frame where the calibration is known) -> their paths."""
        from eliot_lo.io.kitti import devkit_frame
        from eliot_lo.plots import SequenceTracks, Track, plot_comparison

        tracks = {}
        for s in self.sequences:
            runs = {m: self.runs[m][s] for m in self.methods}
            first = next(iter(runs.values()))  # every method ran on the same frames
            Tr = first.T_cam0_lidar
            tracks[s] = SequenceTracks(
                devkit_frame(first.gt_poses, Tr),
                {m: Track(devkit_frame(r.poses, Tr), self.reports[m].sequences[s].errors, r.first_frame)
                 for m, r in runs.items()},
                plane="xz" if Tr is not None else "xy",
                gt_first=first.first_frame,
            )
        return plot_comparison(folder, tracks, {m: self.reports[m].pooled for m in self.methods})

    def to_markdown(self) -> str:
        header, rows = self.rows()
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines) + "\n"


def run_benchmark(
    data_root: str | Path,
    sequences: Sequence[str] | str,
    methods: Sequence[str] | str,
    *,
    method_options: str | Path | Mapping[str, Mapping[str, Any]] | None = None,
    flags: RunFlags | None = None,
    max_frames: int | None = None,
    out_dir: str | Path | None = None,
    overwrite: bool = False,
    progress: bool = True,
    console: Any = None,
) -> BenchmarkReport:
    """Run ``methods`` on ``sequences`` of the KITTI-layout ``data_root``; see the module docs.

    Each method's settings come from :func:`eliot_lo.odometry.registry.resolve_many`:
    ``method_options`` (``{method: {setting: value}}``, or a YAML / JSON file of it) and the
    command line's ``flags`` (weights and device for the learned methods, threads for
    every method), all validated before anything runs. ``out_dir``: also
    write every run's results folder to ``out_dir/METHOD/SEQ``; a non-empty one is refused
    before anything runs, unless ``overwrite`` (then it is replaced). Sequences and methods
    named twice (``7,07``; ``gicp,GICP``) run once. ``flags.rerun`` / ``flags.visualize``:
    one rerun recording of every run (:mod:`eliot_lo.odometry.recording`), committed when
    the benchmark succeeds; ``flags.map``: every run's map (``map.ply`` of its folder).
    """
    from contextlib import nullcontext

    from eliot_lo.core.metrics import merge_reports
    from eliot_lo.io.factory import open_sequences
    from eliot_lo.io.kitti import sequence_name
    from eliot_lo.odometry.pipeline import OdometryPipeline
    from eliot_lo.io.paths import check_output_dir
    from eliot_lo.odometry.results import versions

    seqs = _unique(sequence_name(s) for s in parse_list(sequences))
    meths = _unique(method_name(m) for m in parse_list(methods))
    if not seqs or not meths:
        raise EliotError("the benchmark needs at least one sequence and one method")
    flags = flags or RunFlags()
    settings = resolve_many(meths, method_options, flags)  # refused now, not later
    if out_dir is not None and not overwrite:  # refuse now, not after the first methods ran
        for m in meths:
            for s in seqs:
                check_output_dir(Path(out_dir) / m / s, "results folder", overwrite=False)
    datasets = dict(zip(seqs, open_sequences(data_root, seqs, what="benchmark")))

    per_sequence: dict[str, dict[str, dict[str, Any]]] = {}
    summary: dict[str, dict[str, Any]] = {}
    configs: dict[str, Any] = {}
    results: dict[str, dict[str, Any]] = {}
    reports: dict[str, Any] = {}
    with flags.recording() or nullcontext() as recording:
        for m in meths:
            estimator = make_estimator(m, settings[m])
            configs[m] = estimator.config()
            runs, per_sequence[m], results[m] = [], {}, {}
            total_ms, total_frames = 0.0, 0
            for s, ds in datasets.items():
                pipe = OdometryPipeline(
                    ds, estimator, None if out_dir is None else Path(out_dir) / m / s,
                    max_frames=max_frames, overwrite=overwrite, progress=progress, plots=out_dir is not None,
                    console=console, map=flags.map, recording=recording,
                )
                res = pipe.run()
                results[m][s] = res
                runs.append(res.report)  # the run's own metric, in the devkit's frame
                ok = ~res.skipped
                total_ms += float(res.time_ms[ok].sum())
                total_frames += int(ok.sum())
                per_sequence[m][s] = {"frames": len(res.poses), "skipped": int(res.skipped.sum()), "ms_per_frame": res.ms_per_frame}
            report = reports[m] = merge_reports(runs)
            t_list, r_list = [], []
            for s in seqs:
                sr = report.sequences[s]
                per_sequence[m][s].update(
                    t_rel=sr.t_rel, r_rel=sr.r_rel, segments=sr.segments, ate_rmse=sr.ate_rmse,
                    rpe_trans_rmse=sr.rpe.trans_rmse, rpe_rot_rmse=sr.rpe.rot_rmse,
                )
                t_list.append(sr.t_rel)
                r_list.append(sr.r_rel)
            ms = total_ms / total_frames if total_frames else float("nan")
            summary[m] = {
                "t_rel": report.pooled.t_rel,
                "r_rel": report.pooled.r_rel,
                "segments": report.pooled.num_segments,
                "mean_of_sequences": {
                    "t_rel": float(np.nanmean(t_list)) if np.isfinite(t_list).any() else None,
                    "r_rel": float(np.nanmean(r_list)) if np.isfinite(r_list).any() else None,
                },
                "ms_per_frame": ms,
                "hz": 1000.0 / ms if ms > 0 else float("nan"),
                "frames": total_frames,
            }
    settings = {
        "data_root": str(data_root),
        "max_frames": max_frames,
        "method_configs": configs,
        "metric": "KITTI devkit (eliot_lo.core.metrics), camera frame; ATE after SE(3) alignment",
        "versions": versions(),
    }
    import os

    settings["cpu_count"] = os.cpu_count()
    if any(METHOD_TABLE[m].learned for m in meths):
        import torch

        settings["torch_threads"] = torch.get_num_threads()
        settings["cuda"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return BenchmarkReport(seqs, meths, per_sequence, summary, settings, runs=results, reports=reports)
