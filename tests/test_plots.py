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


def test_comparison_overlays_every_estimate_in_one_colour_each(kitti_gt_root, tmp_path, monkeypatch):
    import eliot_lo.plots as plots
    from eliot_lo.core import geometry as g
    from eliot_lo.core import metrics as m

    saved = {}  # the figures, not rendered (the CLI tests check the PNG files)
    monkeypatch.setattr(plots, "save_figure", lambda fig, path, **kw: saved.setdefault(path.name, fig))
    G = read_poses(kitti_gt_root / "poses" / "07.txt")[:400]
    drift = g.make_se3(g.rot_y(np.arange(len(G)) * 1e-4)) @ G
    part = g.inverse(G[100]) @ G[100:300]  # frames 100-299, from the identity as a run's poses
    tracks = {
        "07": plots.SequenceTracks(G, {"a": plots.Track(drift, m.kitti_sequence_errors(G, drift)),
                                       "b": plots.Track(part, m.kitti_sequence_errors(G[100:300], part), 100)}),
        "x": plots.SequenceTracks(G[:200], {"b": plots.Track(G[:200], m.kitti_sequence_errors(G[:200], G[:200]))}),
    }
    pooled = {"a": tracks["07"].tracks["a"].errors, "b": tracks["07"].tracks["b"].errors}
    written = plots.plot_comparison(tmp_path, tracks, pooled)
    assert [p.name for p in written] == plots.comparison_files(["07", "x"]) == list(saved)
    ax = saved["07_path.png"].axes[0]
    gt_line, a_line, b_line = ax.lines[:3]
    assert [line.get_label() for line in ax.lines[:3]] == ["Ground truth", "a", "b"]
    assert len(gt_line.get_xdata()) == 400  # the frames the estimates cover
    # b is drawn where the ground truth of its frames is (x-z: the camera frame's top view)
    np.testing.assert_allclose(b_line.get_xdata(), G[100:300, 0, 3], atol=1e-4)  # the poses text rounds to 7 digits
    np.testing.assert_allclose(b_line.get_ydata(), G[100:300, 2, 3], atol=1e-4)
    (x_b,) = [line for line in saved["x_path.png"].axes[0].lines if line.get_label() == "b"]
    assert x_b.get_color() == b_line.get_color() != a_line.get_color()  # one colour per name
    (x_err_b,) = [line for line in saved["x_errors.png"].axes[0].lines]
    assert x_err_b.get_color() == b_line.get_color()
    legend = [t.get_text() for t in saved["avg_errors.png"].axes[0].get_legend().get_texts()]
    assert legend == ["a", "b"]
