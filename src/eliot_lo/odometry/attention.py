"""The flow-attention view of ELiOT: where the decoder's queries (keypoints of Q) look in P.

ELiOT's decoder cross-attends from Q's query keypoints to P's keypoint tokens (the paper
calls the result "flow attention": it plays the role of a learned correspondence / scene
flow). :func:`pair_attention` runs the network on a pair and returns the last decoder
layer's cross-attention ``A`` ``[n_query, n_key]`` (mean over heads; row ``j`` = query ``j``
of Q, column ``i`` = keypoint ``i`` of P) with both keypoint sets. :func:`render_attention`
draws, from above (x-y of the LiDAR frame):

1. P's keypoints coloured by the attention they receive (``sum_j A_ji``), over P's points;
2. the flow: for each query ``q_j``, an arrow to its attention-weighted position in P,
   ``sum_i A_ji p_i``, coloured by how peaked the row is (its largest weight);
3. one query (``query=``, default: the most peaked one) with P's keypoints coloured by its
   attention row, the query and its arg-max key marked.

Choices the paper leaves open: which layer (the last) and how heads are combined (mean),
as in the model's ``return_attention``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from eliot_lo.errors import EliotError

__all__ = ["pair_attention", "render_attention"]


def pair_attention(model: Any, points_p: np.ndarray, points_q: np.ndarray, *, seed: int = 0) -> dict[str, np.ndarray]:
    """Prepare both scans, run ELiOT with ``return_attention`` -> numpy arrays:

    ``attention`` ``[n_query, n_key]``, ``keypoints_p`` ``[n_key, 3]``, ``keypoints_q``
    ``[n_query, 3]``, ``points_p`` / ``points_q`` (the prepared network inputs), ``T_p_q``
    ``(4, 4)`` (the predicted motion).
    """
    import torch

    from eliot_lo.core.geometry import dual_quat_to_matrix
    from eliot_lo.model.preprocess import budget_options, prepare_scan

    cfg = model.config
    kw = dict(min_range=cfg.input.min_range, max_range=cfg.input.max_range, **budget_options(cfg.input))
    p = prepare_scan(np.asarray(points_p), cfg.input.num_points, seed=seed, **kw)
    q = prepare_scan(np.asarray(points_q), cfg.input.num_points, seed=seed + 1, **kw)
    device = next(model.parameters()).device
    model.eval()
    with torch.inference_mode():
        out = model(
            torch.from_numpy(p)[None].to(device), torch.from_numpy(q)[None].to(device), return_attention=True
        )
    if "attention" not in out and "q_hat" in out:
        raise EliotError(
            "this model has no decoder attention (head.kind 'kabsch' / 'plane' fits the pose to "
            "its soft correspondences instead); the attention view needs a regression-head model"
        )
    if "attention" not in out or out["attention"] is None:
        raise EliotError("the model returned no attention maps")
    return {
        "attention": out["attention"][0].float().cpu().numpy(),
        "keypoints_p": out["keypoints_p"][0].float().cpu().numpy(),
        "keypoints_q": out["keypoints_q"][0].float().cpu().numpy(),
        "points_p": p,
        "points_q": q,
        "T_p_q": dual_quat_to_matrix(out["dq"][0].double().cpu().numpy()),
    }


def render_attention(
    model: Any,
    points_p: np.ndarray,
    points_q: np.ndarray,
    path: str | Path | None = None,
    *,
    query: int | None = None,
    seed: int = 0,
    title: str | None = None,
):
    """Draw the three panels of the module docs; returns ``(figure, pair_attention dict)``.

    With ``path`` the PNG is written (atomically). ``query``: index of the query of panel 3
    (default: the row with the largest weight).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from eliot_lo.plots import save_figure

    res = pair_attention(model, points_p, points_q, seed=seed)
    A, kp, kq = res["attention"], res["keypoints_p"], res["keypoints_q"]
    n_query, n_key = A.shape
    if query is None:
        query = int(np.argmax(A.max(axis=1)))
    if not 0 <= query < n_query:
        raise EliotError(f"query {query} out of range (the model has {n_query} queries)")
    received = A.sum(axis=0)  # attention each key of P receives
    target = A @ kp  # attention-weighted position in P of each query
    peak = A.max(axis=1)

    fig = Figure(figsize=(16.0, 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    bg = res["points_p"]
    extent = np.abs(np.concatenate([kp[:, :2], kq[:, :2]])).max() * 1.05 + 1e-6
    for ax in axes:
        ax.scatter(bg[:, 0], bg[:, 1], s=0.3, c="0.8", linewidths=0, rasterized=True)
        ax.set_aspect("equal")
        ax.set_xlim(-extent, extent)
        ax.set_ylim(-extent, extent)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, alpha=0.2)

    order = np.argsort(received)
    sc = axes[0].scatter(kp[order, 0], kp[order, 1], c=received[order], s=10, cmap="viridis", linewidths=0)
    fig.colorbar(sc, ax=axes[0], label="attention received (sum over queries)")
    axes[0].set_title(f"P keypoints ({n_key}) by attention received")

    d = target[:, :2] - kq[:, :2]
    q_order = np.argsort(peak)
    qv = axes[1].quiver(
        kq[q_order, 0], kq[q_order, 1], d[q_order, 0], d[q_order, 1], peak[q_order],
        angles="xy", scale_units="xy", scale=1.0, cmap="plasma", width=0.003,
    )
    fig.colorbar(qv, ax=axes[1], label="largest attention weight of the query")
    axes[1].set_title(f"flow of the {n_query} queries (Q -> P)")

    row = A[query]
    r_order = np.argsort(row)
    sc2 = axes[2].scatter(kp[r_order, 0], kp[r_order, 1], c=row[r_order], s=12, cmap="magma_r", linewidths=0)
    best = int(np.argmax(row))
    axes[2].plot(kq[query, 0], kq[query, 1], marker="*", ms=16, color="tab:cyan", mec="k", label=f"query {query} (Q)")
    axes[2].plot(kp[best, 0], kp[best, 1], marker="o", ms=10, mfc="none", mec="tab:red", mew=2, label=f"arg-max key {best} (P)")
    axes[2].legend(loc="upper right", fontsize="small")
    fig.colorbar(sc2, ax=axes[2], label="attention weight")
    axes[2].set_title(f"attention of query {query}")
    if title:
        fig.suptitle(title)
    if path is not None:
        save_figure(fig, path)
    res["query"] = np.array(query)
    return fig, res
