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
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

import numpy as np

from eliot_lo.core.metrics import KITTI_LENGTHS, KITTI_SPEEDS, SequenceErrors
from eliot_lo.io.atomic import atomic_write_bytes

__all__ = ["plot_trajectory", "plot_error_curves", "save_figure"]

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
):
    """Top view of ground truth and estimate(s) ``(N, 4, 4)``; ``est`` may be ``{name: poses}``.

    ``plane="xz"`` for KITTI camera-frame poses (x right, z forward: the devkit's view),
    ``"xy"`` for LiDAR-frame trajectories (x forward, y left, z up).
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
        ax.plot(P[:, i, 3], P[:, j, 3], color=_COLORS[k % len(_COLORS)], lw=1.2, label=name)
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
):
    """The devkit's four error plots in one 2x2 figure; ``errors`` may be ``{name: errors}``.

    Panels: t_rel [%] and r_rel [deg/100 m] versus path length [m] (bins 100..800 m) and
    versus speed [km/h] (bins 2..24 m/s). Bins with fewer than 3 segments are left out, as
    in ``saveErrorPlots``; an error set without segments draws empty axes.
    """
    named = {label: errors} if isinstance(errors, SequenceErrors) else dict(errors)
    fig = _new_figure((10.0, 6.0))
    axes = fig.subplots(2, 2)
    for k, (name, errs) in enumerate(named.items()):
        color = _COLORS[k % len(_COLORS)]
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
    if len(named) > 1 or label != "Estimate":
        axes[0, 0].legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    if path is not None:
        save_figure(fig, path)
    return fig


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
