"""Time the KITTI devkit metric (eliot_lo.core.metrics) on the real ground truth 00-10.

Each sequence's ground truth is evaluated against a perturbed copy (1 % scale error on the
translation increments plus a body-frame yaw bias of 1e-4 rad per frame), the way an
odometry result would be. Prints a table (and JSON with --json) of the best-of-``--repeat``
wall time per sequence for ``kitti_sequence_errors`` and for the full ``kitti_evaluate``
(adds ATE and RPE). Timings are noisy on a shared machine: report the figure with that caveat.

    python3 benchmarks/bench_metrics.py [--root KITTI_GT_FOLDER] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from eliot_lo.core import geometry as g
from eliot_lo.core.metrics import kitti_evaluate, kitti_sequence_errors
from eliot_lo.io.kitti import read_poses
from eliot_lo.sim.trajectory import kitti_gt_root

DEFAULT_ROOT = kitti_gt_root()  # the ground truth shipped with the package


def perturb(P: np.ndarray) -> np.ndarray:
    rel = g.relative_motions(P)
    rel[:, :3, 3] *= 1.01
    return g.accumulate(rel @ g.make_se3(g.rot_y(1e-4)), P[0])


def best_of(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=DEFAULT_ROOT, help="KITTI root with poses/XX.txt")
    ap.add_argument("--sequences", default="00,01,02,03,04,05,06,07,08,09,10")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args()

    rows = []
    pairs = {}
    for sid in args.sequences.split(","):
        gt = read_poses(args.root / "poses" / f"{sid}.txt")
        est = perturb(gt)
        pairs[sid] = (gt, est)
        t_seg = best_of(lambda: kitti_sequence_errors(gt, est), args.repeat)
        t_all = best_of(lambda: kitti_evaluate({sid: (gt, est)}), args.repeat)
        errs = kitti_sequence_errors(gt, est)
        rows.append(
            {"sequence": sid, "poses": len(gt), "segments": errs.num_segments, "t_rel": errs.t_rel,
             "r_rel": errs.r_rel, "seconds_devkit": t_seg, "seconds_full": t_all}
        )
    t_total = best_of(lambda: kitti_evaluate(pairs), args.repeat)

    print(f"{'seq':>4} {'poses':>6} {'segments':>8} {'t_rel %':>8} {'r_rel':>8} {'devkit s':>9} {'full s':>8}")
    for r in rows:
        print(f"{r['sequence']:>4} {r['poses']:>6} {r['segments']:>8} {r['t_rel']:8.3f} {r['r_rel']:8.3f} "
              f"{r['seconds_devkit']:9.4f} {r['seconds_full']:8.4f}")
    print(f"all 00-10 with ATE/RPE (kitti_evaluate): {t_total:.3f} s (best of {args.repeat})")
    if args.json:
        args.json.write_text(json.dumps({"sequences": rows, "seconds_all": t_total}, indent=2) + "\n")


if __name__ == "__main__":
    main()
