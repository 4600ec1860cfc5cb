"""The compiled ball query (:mod:`eliot_lo.model.kernels`) against the k-d tree path, in turns.

Two workloads, one thread (both paths are single-threaded), milliseconds per call (median of
the rounds, each round both paths in turn over the same inputs):

* ``pairs``: the ball queries of the shipped network's three correspondence passes (their
  centres, Q's points, radius and ``k``, captured from streaming ``--frames`` scans of a
  drive; per pair: the sum of its three queries).
* ``sizes``: the first points of a prepared scan (``N`` of them, a random subset of the raw
  scan where ``N`` is larger than the budget) and 1024 of them as centres, per radius.

Every call's indices are checked equal between the paths. Example::

    python3 benchmarks/bench_kernels.py --data /work/data/heldout_any --sequence 07 \\
        --json benchmarks/results/2026-12-25-cpu2/kernels.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def _time(f, rounds: int) -> list[float]:
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        f()
        out.append(1e3 * (time.perf_counter() - t))
    return out


def captured_queries(data: Path, sequence: str, frames: int) -> list[list[tuple]]:
    """The ``(pts, ctr, radii, nsamples)`` of every flow ball query, grouped by pair."""
    import torch

    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.model import flow
    from eliot_lo.odometry.base import as_scan
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor, shipped_weights

    net = EliotPredictor(EliotConfig(weights=shipped_weights()))
    seq = KittiSequence(data, sequence)
    pairs: list[list[tuple]] = []
    original = flow.FlowEmbedding.forward

    def capture(self, p, f, q_points, g):
        pairs[-1].append((q_points[0].numpy().copy(), p[0].numpy().copy(), [self.radius], [self.k]))
        return original(self, p, f, q_points, g)

    flow.FlowEmbedding.forward = capture
    try:
        ref = None
        with torch.no_grad():
            for k in range(min(frames, len(seq))):
                feat = net.encode([net.prepare(as_scan(seq[k]))])
                if ref is not None:
                    pairs.append([])
                    net.motion(ref, feat)
                ref = feat
    finally:
        flow.FlowEmbedding.forward = original
    return pairs


def _paths(pts: np.ndarray, ctr: np.ndarray, radii: list[float], ks: list[int]):
    from scipy.spatial import cKDTree

    from eliot_lo.model import kernels, sampling

    scale = max(1.0, float(np.abs(pts).max()), float(np.abs(ctr).max()))
    return (
        lambda: sampling._ball_rows(cKDTree(pts), pts, ctr, radii, ks, scale),
        lambda: [kernels.ball_query_first(pts, ctr, r, k) for r, k in zip(radii, ks)],
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="KITTI-layout root")
    ap.add_argument("--sequence", default="07")
    ap.add_argument("--frames", type=int, default=21)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    import torch

    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.model import kernels

    torch.set_num_threads(1)
    if not kernels.enabled():
        raise SystemExit("numba is not importable (or ELIOT_NO_JIT is set): nothing to compare")
    results: dict = {"sequence": args.sequence}
    pairs = captured_queries(args.data, args.sequence, args.frames)
    calls = [q for pair in pairs for q in pair]
    for pts, ctr, radii, ks in calls:  # compile, and check the indices once
        tree, jit = _paths(pts, ctr, radii, ks)
        assert all(np.array_equal(a, b) for a, b in zip(tree(), jit())), "paths differ"
    fns = [_paths(*q) for q in calls]
    t_tree, t_jit = [], []
    for _ in range(args.rounds):
        t_tree += _time(lambda: [f() for f, _ in fns], 1)
        t_jit += _time(lambda: [g() for _, g in fns], 1)
    per_pair = {"kdtree_ms": float(np.median(t_tree)) / len(pairs), "jit_ms": float(np.median(t_jit)) / len(pairs)}
    results["pairs"] = {"pairs": len(pairs), "queries": len(calls), **per_pair}
    print(f"shipped network, {len(pairs)} pairs of {args.sequence}: ball queries per pair "
          f"k-d tree {per_pair['kdtree_ms']:.2f} ms, compiled {per_pair['jit_ms']:.2f} ms")  # fmt: skip

    raw = KittiSequence(args.data, args.sequence)[0][:, :3].astype(np.float32)
    rng = np.random.default_rng(0)
    rows = []
    for n in (1024, 4096, 8192, 16384):
        pts = raw[rng.permutation(len(raw))[:n]] if n < len(raw) else raw
        ctr = pts[rng.permutation(len(pts))[:1024]]
        for r, k in ((0.5, 32), (1.0, 64), (3.0, 32), (6.0, 32)):
            tree, jit = _paths(pts, ctr, [r], [k])
            assert all(np.array_equal(a, b) for a, b in zip(tree(), jit()))
            a = [], []
            for _ in range(max(3, args.rounds // 3)):
                a[0].extend(_time(tree, 1))
                a[1].extend(_time(jit, 1))
            row = {"points": n, "centres": len(ctr), "radius": r, "k": k,
                   "kdtree_ms": float(np.median(a[0])), "jit_ms": float(np.median(a[1]))}  # fmt: skip
            rows.append(row)
            print(f"N {n:6d}  r {r:3.1f}  k {k:2d}: k-d tree {row['kdtree_ms']:6.2f} ms, compiled {row['jit_ms']:6.2f} ms")
    results["sizes"] = rows
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
