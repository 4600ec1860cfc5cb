"""Figures: trajectory top views and the KITTI devkit's error curves.

Built on ``matplotlib.figure.Figure`` with the Agg canvas directly (no ``pyplot``, no global
backend switch), so the functions work headless and never disturb a caller's own matplotlib
state. Each function returns the ``Figure``; with ``path`` it is also saved as PNG
(atomically: a reader never sees a half-written image).

* :func:`plot_trajectory` is the devkit's ``plotPathPlot``: ground truth and estimate(s)
  seen from above with equal axes and the start marked. KITTI camera-frame poses are viewed
  in the x-z plane (``plane="xz"``, like the devkit); LiDAR-frame ``T_world_lidar`` in x-y.
* :func:`plot_error_curves` is ``plotErrorPlots``: translation error [%] and rotation error
  [deg/100 m] versus path length [m] and versus speed [km/h] (the devkit's x-axis unit for
  speed; its rotation axis is deg/m, here the paper's deg/100 m). Every panel starts at 0 on
  both axes, ends one bin (100 m, 2 m/s) after the last point and 15 % above the highest,
  so no curve runs along the frame and a single bin is not drawn on a 10 m wide axis.
* :func:`plot_comparison` writes the overlay of several estimates (``eliot evaluate GT EST
  EST ...``, ``eliot benchmark --plots``, ``eliot demo``): per sequence the top view of the
  ground truth and every estimate and their error curves, and every estimate's curves over
  all its sequences (:func:`comparison_files` names them).
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from eliot_lo.core.geometry import inverse
from eliot_lo.core.metrics import KITTI_LENGTHS, KITTI_SPEEDS, SequenceErrors
from eliot_lo.io.atomic import atomic_write_bytes

__all__ = [
    "SequenceTracks",
    "Track",
    "comparison_files",
    "plot_comparison",
    "plot_error_curves",
    "plot_trajectory",
    "save_figure",
]

_PLANES = {"xz": (0, 2), "xy": (0, 1), "yz": (1, 2)}
_GT_STYLE = {"color": "#d62728", "lw": 1.5}
#: headroom above the highest point of an error panel
_Y_HEADROOM = 1.15
_COLORS = ["#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#7f7f7f"]


def _new_figure(figsize: tuple[float, float]):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: str | Path, *, dpi: int = 120) -> Path:
    """Save ``fig`` as PNG at ``path`` atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return atomic_write_bytes(path, buf.getvalue())


def _as_named(est, default: str) -> dict[str, np.ndarray]:
    if est is None:
        return {}
    if isinstance(est, Mapping):
        return {str(k): np.asarray(v) for k, v in est.items()}
    return {default: np.asarray(est)}


def plot_trajectory(
    gt: np.ndarray | None,
    est: np.ndarray | Mapping[str, np.ndarray] | None,
    path: str | Path | None = None,
    *,
    plane: Literal["xz", "xy", "yz"] = "xz",
    title: str | None = None,
    gt_label: str = "Ground truth",
    est_label: str = "Estimate",
    colors: Mapping[str, str] | None = None,
):
    """Top view of ground truth and estimate(s) ``(N, 4, 4)``; ``est`` may be ``{name: poses}``.

    ``plane="xz"`` for KITTI camera-frame poses (x right, z forward: the devkit's view),
    ``"xy"`` for LiDAR-frame trajectories (x forward, y left, z up). ``colors``: name ->
    colour (default: a fixed cycle in the order given).
    """
    if plane not in _PLANES:
        raise ValueError(f"plane must be one of {sorted(_PLANES)}, got {plane!r}")
    i, j = _PLANES[plane]
    fig = _new_figure((6.0, 6.0))
    ax = fig.add_subplot()
    start = None
    if gt is not None:
        G = np.asarray(gt)
        ax.plot(G[:, i, 3], G[:, j, 3], label=gt_label, **_GT_STYLE)
        start = G[0, :3, 3]
    for k, (name, P) in enumerate(_as_named(est, est_label).items()):
        ax.plot(P[:, i, 3], P[:, j, 3], color=_colour(colors, name, k), lw=1.2, label=name)
        if start is None:
            start = P[0, :3, 3]
    if start is not None:
        ax.plot(start[i], start[j], "ks", ms=7, mfc="none", mew=2, label="Sequence start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{plane[0]} [m]")
    ax.set_ylabel(f"{plane[1]} [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    if title:
        ax.set_title(title)
    if path is not None:
        save_figure(fig, path)
    return fig


def plot_error_curves(
    errors: SequenceErrors | Mapping[str, SequenceErrors],
    path: str | Path | None = None,
    *,
    title: str | None = None,
    label: str = "Estimate",
    colors: Mapping[str, str] | None = None,
):
    """The devkit's four error plots in one 2x2 figure; ``errors`` may be ``{name: errors}``.

    Panels: t_rel [%] and r_rel [deg/100 m] versus path length [m] (bins 100..800 m) and
    versus speed [km/h] (bins 2..24 m/s). Bins with fewer than 3 segments are left out, as
    in ``saveErrorPlots``; an error set without segments draws empty axes. ``colors`` as in
    :func:`plot_trajectory`.
    """
    named = {label: errors} if isinstance(errors, SequenceErrors) else dict(errors)
    fig = _new_figure((10.0, 6.0))
    axes = fig.subplots(2, 2)
    for k, (name, errs) in enumerate(named.items()):
        color = _colour(colors, name, k)
        by_len, by_speed = errs.by_length(), errs.by_speed()
        style = {"color": color, "marker": "s", "mfc": "none", "lw": 1.2, "label": name}
        axes[0, 0].plot(by_len.x, by_len.t_rel, **style)
        axes[0, 1].plot(by_len.x, by_len.r_rel, **style)
        axes[1, 0].plot(by_speed.x * 3.6, by_speed.t_rel, **style)
        axes[1, 1].plot(by_speed.x * 3.6, by_speed.r_rel, **style)
    length_bin = KITTI_LENGTHS[1] - KITTI_LENGTHS[0]
    speed_bin = (KITTI_SPEEDS[1] - KITTI_SPEEDS[0]) * 3.6
    for ax, (xl, yl, x_bin) in zip(
        axes.ravel(),
        [
            ("Path length [m]", "Translation error [%]", length_bin),
            ("Path length [m]", "Rotation error [deg/100 m]", length_bin),
            ("Speed [km/h]", "Translation error [%]", speed_bin),
            ("Speed [km/h]", "Rotation error [deg/100 m]", speed_bin),
        ],
    ):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        _error_axis_limits(ax, x_bin)
        ax.grid(True, alpha=0.3)
    if not isinstance(errors, SequenceErrors) or label != "Estimate":  # named estimates
        axes[0, 0].legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    if path is not None:
        save_figure(fig, path)
    return fig


def _colour(colors: Mapping[str, str] | None, name: str, k: int) -> str:
    """The colour of estimate ``name``, the ``k``-th of a figure."""
    if colors is not None and name in colors:
        return colors[name]
    return _COLORS[k % len(_COLORS)]


def _error_axis_limits(ax, x_bin: float) -> None:
    """Both axes from 0; x one bin past the last point, y 15 % above the highest (see the
    module docs); an empty panel spans two bins and 0..1."""
    xs = [np.asarray(line.get_xdata(), dtype=float) for line in ax.lines]
    ys = [np.asarray(line.get_ydata(), dtype=float) for line in ax.lines]
    x = np.concatenate(xs) if xs else np.zeros(0)
    y = np.concatenate(ys) if ys else np.zeros(0)
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    ax.set_xlim(0.0, (float(x.max()) if len(x) else x_bin) + x_bin)
    top = float(y.max()) if len(y) else 0.0
    ax.set_ylim(0.0, top * _Y_HEADROOM if top > 0 else 1.0)


@dataclass(frozen=True)
class Track:
    """One estimate of one sequence in :func:`plot_comparison`."""

    poses: np.ndarray  # (N, 4, 4), in the frame of the ground truth it is scored against
    errors: SequenceErrors  # its devkit errors on the sequence
    first_frame: int = 0  # the ground-truth frame of poses[0]


@dataclass(frozen=True)
class SequenceTracks:
    """The ground truth of one sequence and its estimates, for :func:`plot_comparison`."""

    gt: np.ndarray  # (M, 4, 4) ground truth of frames gt_first .. gt_first + M - 1
    tracks: Mapping[str, Track] = field(default_factory=dict)  # name -> estimate
    plane: Literal["xz", "xy", "yz"] = "xz"  # the top view (see plot_trajectory)
    gt_first: int = 0


def comparison_files(sequences: Iterable[str]) -> list[str]:
    """The files :func:`plot_comparison` writes for the sequence ids ``sequences``."""
    return [f"{sid}_{kind}.png" for sid in sequences for kind in ("path", "errors")] + ["avg_errors.png"]


def plot_comparison(
    folder: str | Path, sequences: Mapping[str, SequenceTracks], pooled: Mapping[str, SequenceErrors]
) -> list[Path]:
    """Write the overlay figures of several estimates into ``folder`` -> their paths.

    Per sequence ``SID_path.png``: the top view of the ground truth, over the frames the
    estimates cover, and of every estimate, each drawn from the ground-truth pose of its first
    frame (``G[first] inv(P[0]) P``: an estimate that starts at the identity, as KITTI poses
    do, starts where the ground truth is; a full-length one is drawn as it is); and
    ``SID_errors.png``: the devkit's error curves (path length and speed) of every estimate.
    ``avg_errors.png``: each estimate's curves over all its sequences (``pooled``, name ->
    errors). One colour per estimate name in every figure.
    """
    folder = Path(folder)
    names = list(dict.fromkeys([*pooled, *(n for seq in sequences.values() for n in seq.tracks)]))
    colors = {n: _COLORS[k % len(_COLORS)] for k, n in enumerate(names)}
    written = []
    for sid, seq in sequences.items():
        tracks = seq.tracks
        lo = min((t.first_frame for t in tracks.values()), default=seq.gt_first)
        hi = max((t.first_frame + len(t.poses) for t in tracks.values()), default=seq.gt_first + len(seq.gt))
        G = np.asarray(seq.gt)
        gt = G[max(lo - seq.gt_first, 0) : max(hi - seq.gt_first, 0)]
        placed = {}
        for n, t in tracks.items():
            P = np.asarray(t.poses)
            anchor = G[t.first_frame - seq.gt_first] if 0 <= t.first_frame - seq.gt_first < len(G) else P[0]
            placed[n] = anchor @ inverse(P[0]) @ P
        title = f"Sequence {sid}"
        plot_trajectory(gt if len(gt) else None, placed, folder / f"{sid}_path.png", plane=seq.plane, title=title,
                        colors=colors)
        plot_error_curves({n: t.errors for n, t in tracks.items()}, folder / f"{sid}_errors.png", title=title,
                          colors=colors)
        written += [folder / f"{sid}_path.png", folder / f"{sid}_errors.png"]
    plot_error_curves(dict(pooled), folder / "avg_errors.png", title="All sequences", colors=colors)
    return [*written, folder / "avg_errors.png"]
