"""Which pass of the ELiOT network makes a pair's rotation error: coarse, main or refine.

The network's pair stage fits a pose three times: the coarse pass (``dq_init``, every 2nd
keypoint in a 6 m ball), the main pass (``dq_coarse``: its plane head, before the refine
pass) and the refine pass (``dq``, the output). For the consecutive pairs of a KITTI-layout
sequence this prints, per pass, the roll / pitch / yaw error of a pair (the rotation vector
of ``inv(T_gt) @ T_est`` in the LiDAR frame: x forward, y left, z up, so pitch is about y):
its gain (the slope of the error over the true change: -0.2 means the pair's change comes
out a fifth too small; none where the true changes spread less than
:data:`MIN_TRUE_STD_MDEG`, a straight drive's yaw) and its standard deviation in
millidegrees, and the median translation error in mm. The true changes' standard
deviations come first: a gain over changes much smaller than the error's spread is noise.

Example (the VLP-16 pitch of ``benchmarks/results/2026-12-25-cpu2/speed.md``)::

    python3 benchmarks/pass_errors.py --data /work/data/fresh --sequences 68,69 --frames 200
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

#: a gain is fitted only over true changes that spread more than this (mdeg)
MIN_TRUE_STD_MDEG = 20.0
#: the result keys of the three passes, first to last
PASSES = {"coarse": "dq_init", "main": "dq_coarse", "refine (output)": "dq"}


def pass_errors(data: Path, sequence: str, frames: int, threads: int) -> dict:
    """The statistics of the module docstring for one sequence."""
    import torch

    from eliot_lo.core.geometry import dual_quat_to_matrix, inverse, matrix_to_axis_angle, relative
    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.odometry.base import as_scan
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor, shipped_weights

    torch.set_num_threads(threads)
    seq = KittiSequence(data, sequence)
    net = EliotPredictor(EliotConfig(weights=shipped_weights()))
    est: dict[str, list[np.ndarray]] = {name: [] for name in PASSES}
    truth, ref = [], None
    for k in range(min(frames, len(seq))):
        feat = net.encode([net.prepare(as_scan(seq[k]))])
        if ref is not None:
            with torch.inference_mode():
                out = net.model.forward_features(ref, feat)
            for name, key in PASSES.items():
                est[name].append(dual_quat_to_matrix(out[key][0].double().numpy()))
            truth.append(relative(seq.gt_poses[k - 1], seq.gt_poses[k]))
        ref = feat
    gt = np.array(truth)
    g = np.degrees(matrix_to_axis_angle(gt[:, :3, :3]))
    result = {"pairs": len(gt), "true_std_mdeg": dict(zip(("roll", "pitch", "yaw"), (1e3 * g.std(axis=0)).tolist()))}
    for name, T in est.items():
        T = np.array(T)
        E = inverse(gt) @ T
        e = np.degrees(matrix_to_axis_angle(E[:, :3, :3]))
        row = {"t_median_mm": float(1e3 * np.median(np.linalg.norm(E[:, :3, 3], axis=1)))}
        for i, axis in enumerate(("roll", "pitch", "yaw")):
            spread = 1e3 * g[:, i].std() > MIN_TRUE_STD_MDEG
            row[f"{axis}_gain"] = float(np.polyfit(g[:, i], e[:, i], 1)[0]) if spread else None
            row[f"{axis}_std_mdeg"] = float(1e3 * e[:, i].std())
        result[name] = row
    return result


def _gain(g: float | None) -> str:
    return "  -   " if g is None else f"{g:+.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="KITTI-layout root with ground truth")
    ap.add_argument("--sequences", required=True, help="comma-separated sequence ids")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results = {}
    for s in [x.strip() for x in args.sequences.split(",") if x.strip()]:
        r = results[s] = pass_errors(args.data, s, args.frames, args.threads)
        print(f"{s} ({r['pairs']} pairs; true change std, mdeg: "
              + ", ".join(f"{a} {v:.0f}" for a, v in r["true_std_mdeg"].items()) + ")")  # fmt: skip
        for name in PASSES:
            row = r[name]
            cells = "  ".join(f"{a} {_gain(row[f'{a}_gain'])} / {row[f'{a}_std_mdeg']:.0f}" for a in ("roll", "pitch", "yaw"))
            print(f"  {name:16s} gain / std mdeg: {cells}   t {row['t_median_mm']:.0f} mm")
    if args.json:
        args.json.write_text(json.dumps({"command": "python3 benchmarks/pass_errors.py " + " ".join(
            f"--{k} {v}" for k, v in vars(args).items() if v is not None and k != "json"), "sequences": results}, indent=2))


if __name__ == "__main__":
    main()
