"""Per-pair errors of ``eliot odometry`` results folders: how much of a drive's drift is
noise and how much a bias.

For every consecutive pair of a results folder (``poses_kitti.txt`` against ``gt_kitti.txt``,
both in the KITTI camera frame: x right, y down, z forward), the error motion
``E = inv(T_gt) @ T_est`` and its rotation vector. Prints per folder:

* the median translation error of a pair (mm) and how many pairs are more than 0.2 m off
  (gross pairs; the statistics below leave them out);
* yaw (about the camera's y axis) and pitch (about its x axis) error per pair: mean (a bias
  that accumulates along the drive) and standard deviation (noise), in millidegrees;
* the pitch gain: the slope of the pitch error over the true pitch change of the pair
  (-0.2: the pair's pitch change is underestimated by a fifth).

Example (the keypoint comparison of ``benchmarks/results/2026-12-24-cpu2/keypoints.md``)::

    eliot odometry /work/data/fresh -s 67 -m eliot -o /tmp/r67 --frames 0:200
    eliot odometry /work/data/fresh -s 67 -m eliot -o /tmp/r67_512 --frames 0:200 -c keypoints512.yaml
    python3 benchmarks/pair_errors.py /tmp/r67 /tmp/r67_512
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

#: a pair whose translation error is above this (m) is gross, left out of the statistics
GROSS_M = 0.2


def pair_errors(folder: Path) -> dict:
    """The statistics of the module docstring for one results folder."""
    from eliot_lo.core.geometry import inverse, matrix_to_axis_angle, relative_motions
    from eliot_lo.io.kitti import read_poses

    est, gt = read_poses(folder / "poses_kitti.txt"), read_poses(folder / "gt_kitti.txt")
    if est.shape != gt.shape:
        raise SystemExit(f"{folder}: {len(est)} poses against {len(gt)} ground-truth poses")
    rel_est, rel_gt = relative_motions(est), relative_motions(gt)
    E = inverse(rel_gt) @ rel_est
    t_err = np.linalg.norm(E[:, :3, 3], axis=1)
    rot_err = np.degrees(matrix_to_axis_angle(E[:, :3, :3])) * 1000.0  # mdeg
    rot_gt = np.degrees(matrix_to_axis_angle(rel_gt[:, :3, :3])) * 1000.0
    ok = t_err <= GROSS_M
    pitch_gt, pitch_err = rot_gt[ok, 0], rot_err[ok, 0]
    gain = float(np.polyfit(pitch_gt, pitch_err, 1)[0]) if ok.sum() > 2 else float("nan")
    return {
        "pairs": int(len(E)),
        "gross": int((~ok).sum()),
        "median_t_mm": float(np.median(t_err) * 1000.0),
        "yaw_mean_mdeg": float(rot_err[ok, 1].mean()),
        "yaw_std_mdeg": float(rot_err[ok, 1].std()),
        "pitch_mean_mdeg": float(pitch_err.mean()),
        "pitch_std_mdeg": float(pitch_err.std()),
        "pitch_gain": gain,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", type=Path, nargs="+", help="results folders of eliot odometry")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = {str(f): pair_errors(f) for f in args.folders}
    print("| folder | pairs | gross | median mm | yaw mean / std mdeg | pitch mean / std mdeg | pitch gain |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, r in rows.items():
        print(f"| {name} | {r['pairs']} | {r['gross']} | {r['median_t_mm']:.1f} | "
              f"{r['yaw_mean_mdeg']:+.1f} / {r['yaw_std_mdeg']:.1f} | "
              f"{r['pitch_mean_mdeg']:+.1f} / {r['pitch_std_mdeg']:.1f} | {r['pitch_gain']:+.3f} |")
    if args.json:
        args.json.write_text(json.dumps({"command": " ".join(sys.argv), "folders": rows}, indent=2))


if __name__ == "__main__":
    main()
