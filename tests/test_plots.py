"""eliot_lo.plots: the figures of results folders and ``eliot evaluate``."""

import numpy as np

from eliot_lo.io.kitti import read_poses


def test_error_plot_axes_have_margins_and_sensible_ranges(kitti_gt_root):
    from eliot_lo.core import geometry as g
    from eliot_lo.core import metrics as m
    from eliot_lo.plots import plot_error_curves

    G = read_poses(kitti_gt_root / "poses" / "07.txt")[:200]  # one 100 m bin only
    est = g.make_se3(g.rot_y(np.arange(len(G)) * 2e-5)) @ G
    fig = plot_error_curves(m.kitti_sequence_errors(G, est))
    for ax in fig.axes:
        x0, x1 = ax.get_xlim()
        y0, y1 = ax.get_ylim()
        xs = np.concatenate([line.get_xdata() for line in ax.lines])
        ys = np.concatenate([line.get_ydata() for line in ax.lines])
        assert x0 == 0.0 and y0 == 0.0
        assert x1 >= xs.max() + 7 and x1 - x0 >= 30  # not a 95-105 m axis
        assert y1 >= 1.1 * ys.max()  # the curve does not run along the frame
    length_ax = fig.axes[0]
    assert length_ax.get_xlim() == (0.0, 200.0)
