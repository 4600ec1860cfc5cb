"""How much of the network's point budget lies above the ground (the ground-aware budget's question).

A random budget over a LiDAR scan is dominated by the dense near-range ground rings, which
look the same in P and Q whatever the motion. This script draws the budget of the shipped
model's input (``num_points`` points within ``max_range``) from scans of a KITTI-layout
root, four ways, and prints the mean share of the budget above ``ground_z``:

* ``uniform``: :func:`eliot_lo.model.preprocess.prepare_scan` as the shipped weights use it;
* ``voxel 0.1 m`` / ``voxel 0.3 m``: the training data's voxel subsample first (the first
  point of every cube, ``data.subsample = voxel``), then the uniform draw;
* ``ground_share 0.3``: the ground-aware budget (``input.ground_share``).

Example::

    python3 benchmarks/bench_budget.py --data /tmp/sim_cpu_flow --sequences 00,01,02,03,04,05,06
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def voxel_first(points: np.ndarray, size: float) -> np.ndarray:
    """The first point of every ``size`` cube (the training data's voxel subsample)."""
    keys = np.floor(points[:, :3] / size).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def main() -> None:
    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.model.config import load_model_config
    from eliot_lo.model.preprocess import prepare_scan

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="KITTI-layout root")
    ap.add_argument("--sequences", default="00,01,02,03,04,05,06")
    ap.add_argument("--scans", type=int, default=20, help="scans per sequence, evenly spaced")
    ap.add_argument("--model", default="small_flow", help="model preset whose input settings are used")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    inp = load_model_config(args.model).input
    crop = dict(min_range=inp.min_range, max_range=inp.max_range)
    ways = {
        "uniform": lambda s, k: prepare_scan(s, inp.num_points, seed=k, **crop),
        "voxel 0.1 m": lambda s, k: prepare_scan(voxel_first(s, 0.1), inp.num_points, seed=k, **crop),
        "voxel 0.3 m": lambda s, k: prepare_scan(voxel_first(s, 0.3), inp.num_points, seed=k, **crop),
        "ground_share 0.3": lambda s, k: prepare_scan(s, inp.num_points, seed=k, ground_share=0.3,
                                                      ground_z=inp.ground_z, **crop),
    }  # fmt: skip
    shares: dict[str, list[float]] = {w: [] for w in ways}
    for sid in args.sequences.split(","):
        seq = KittiSequence(args.data, sid)
        for k in np.linspace(0, len(seq) - 1, args.scans).astype(int):
            scan = seq[int(k)]
            for w, draw in ways.items():
                shares[w].append(float((draw(scan, int(k))[:, 2] >= inp.ground_z).mean()))
    out = {w: {"mean": float(np.mean(v)), "min": float(np.min(v)), "max": float(np.max(v))} for w, v in shares.items()}
    print(f"share of the {inp.num_points}-point budget above z = {inp.ground_z} m "
          f"({len(shares['uniform'])} scans of {args.sequences}):")  # fmt: skip
    for w, r in out.items():
        print(f"  {w:18s} mean {r['mean']:.3f}  (min {r['min']:.3f}, max {r['max']:.3f})")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
