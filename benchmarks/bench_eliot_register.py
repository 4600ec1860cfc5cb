"""Does ELiOT register? Its t_rel / r_rel on held-out simulated drives, against the constant predictors.

Simulates (once; kept in ``--data``) held-out drives that no training preset uses:

* ``07``, ``08``, ``09``, ``10``: the first ``--frames`` frames of the real KITTI trajectories;
* ``21``, ``22``: ``--trajectory random`` drives with seeds 101 and 102;
* ``31``: a random drive with hard stops and sharp turns (seed 103, braking up to 8 m/s^2,
  lateral acceleration up to 6 m/s^2), where a constant-velocity guess is poor;
* ``41``, ``42``: every 3rd scan of KITTI 07 and 10 (about 3 m between scans at speed);
* ``43``, ``44``: KITTI 07 and 10 with dropped scans (gaps of 1 to 3 frames at random);
* ``45``: every 3rd scan of the hard drive ``31``;
* ``46``: the hard drive ``31`` with dropped scans (gaps of 1 to 3 frames, as ``43``).

and runs ``eliot``, ``gicp`` and ``eliot_gicp`` on them with
:func:`eliot_lo.odometry.benchmark.run_benchmark` (the code of ``eliot benchmark``), plus
the constant-motion baselines (identity; the mean motion of the training data when
``--train-root`` is given). Prints one table per group; ``--json`` saves everything.

Example (the figures of the weights README)::

    python3 benchmarks/bench_eliot_register.py --data /tmp/eliot_heldout \\
        --weights src/eliot_lo/weights/eliot_small_c2f_sim_any.safetensors --json r.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HELDOUT = {"07": ("07", 0), "08": ("08", 0), "09": ("09", 0), "10": ("10", 0),
           "21": ("random", 101), "22": ("random", 102)}  # fmt: skip
HARD = {"31": "hard", "41": "07/3", "42": "10/3", "43": "07/drop", "44": "10/drop", "45": "hard/3",
        "46": "hard/drop"}  # fmt: skip
#: dropped scans: the gap between consecutive kept scans is drawn from 1..3 frames (seed 7),
#: so a constant-velocity guess (the last motion again) is off by one or two frames' motion
#: whenever the gap changes; neither method sees timestamps
DROP_GAPS, DROP_SEED = (1, 2, 3), 7


def _dropped(n: int) -> np.ndarray:
    """Indices of ``n`` kept frames with random gaps of :data:`DROP_GAPS`."""
    gaps = np.random.default_rng(DROP_SEED).choice(DROP_GAPS, size=n - 1)
    return np.concatenate([[0], np.cumsum(gaps)])


def _hard_drive(frames: int, seed: int = 103) -> tuple[np.ndarray, np.ndarray]:
    from eliot_lo.sim.trajectory import random_drive

    return random_drive(frames, seed=seed, max_decel=8.0, max_lateral_accel=6.0)


def ensure(root: Path, seq: str, spec, frames: int) -> None:
    from eliot_lo.sim import load_trajectory, simulate_sequence

    velo = root / "sequences" / seq / "velodyne"
    if velo.is_dir() and len(list(velo.glob("*.bin"))) >= 2:
        return
    if isinstance(spec, tuple):
        T, t = load_trajectory(spec[0], frames=range(frames), seed=spec[1])
        seed = spec[1]
    elif spec == "hard":
        T, t = _hard_drive(frames)
        seed = 103
    elif spec == "hard/3":  # every 3rd scan of the hard drive
        T, t = _hard_drive(3 * frames)
        T, t, seed = T[::3], t[::3], 103
    elif spec == "hard/drop":  # the hard drive with dropped scans
        keep = _dropped(frames)
        T, t = _hard_drive(int(keep[-1]) + 1)
        T, t, seed = T[keep], t[keep], 103
    elif spec.endswith("/drop"):  # a KITTI trajectory with dropped scans
        keep = _dropped(frames)
        T, t = load_trajectory(spec.split("/")[0], frames=range(int(keep[-1]) + 1))
        T, t, seed = T[keep], t[keep], 0
    else:  # "07/3": every 3rd scan of a KITTI trajectory
        base, step = spec.split("/")
        T, t = load_trajectory(base, frames=range(0, frames * int(step), int(step)))
        seed = 0
    print(f"[sim] {seq} ({spec}, {len(T)} frames)", file=sys.stderr)
    simulate_sequence(root, seq, T, t, seed=seed, overwrite=True, progress=False)


def baselines(root: Path, seqs: list[str], train_root: Path | None) -> dict[str, dict]:
    """t_rel / r_rel of standing still and of the mean training motion on ``seqs``."""
    from eliot_lo.core.geometry import accumulate, mean_motion, relative_motions
    from eliot_lo.io.kitti import KittiSequence, kitti_evaluate_lidar

    motions = {"identity": np.eye(4)}
    if train_root is not None:
        rel = []
        for d in sorted((train_root / "poses").glob("*.txt")):
            if d.stem in seqs:
                continue
            rel.append(relative_motions(KittiSequence(train_root, d.stem).gt_poses))
        motions["mean training motion"] = mean_motion(np.concatenate(rel))
    out = {}
    for name, T in motions.items():
        per = {}
        for s in seqs:
            seq = KittiSequence(root, s)
            gt = seq.gt_poses
            est = accumulate(np.broadcast_to(T, (len(gt) - 1, 4, 4)), T_world_first=gt[0])
            per[s] = (gt, est, None if seq.calib is None else seq.calib.Tr)
        rep = kitti_evaluate_lidar(per, lengths=[100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0])
        out[name] = {s: (r.t_rel, r.r_rel) for s, r in rep.sequences.items()}
        out[name]["pooled"] = (rep.pooled.t_rel, rep.pooled.r_rel)
    return out


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="KITTI-layout root for the held-out drives")
    ap.add_argument("--weights", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--methods", default="eliot,gicp,eliot_gicp")
    ap.add_argument("--train-root", type=Path, default=None, help="training root (mean-motion baseline)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--groups", default="heldout,hard")
    ap.add_argument("--out", type=Path, default=None, help="also keep every run's results folder here")
    args = ap.parse_args()

    from eliot_lo.odometry.benchmark import run_benchmark
    from eliot_lo.odometry.registry import RunFlags

    results = {}
    for group in args.groups.split(","):
        specs = HELDOUT if group == "heldout" else HARD
        for seq, spec in specs.items():
            ensure(args.data, seq, spec, args.frames)
        seqs = list(specs)
        table = run_benchmark(args.data, seqs, [m.strip() for m in args.methods.split(",")],
                              flags=RunFlags(weights=args.weights, threads=args.threads), progress=False, overwrite=True,
                              out_dir=None if args.out is None else args.out / group)  # fmt: skip
        print(f"\n## {group}: {', '.join(f'{s}={specs[s]}' for s in seqs)}")
        print(table.to_markdown())
        results[group] = {"table": table.to_dict(), "baselines": baselines(args.data, seqs, args.train_root)}
        for name, per in results[group]["baselines"].items():
            cells = " | ".join(f"{s} {_fmt(v[0])}/{_fmt(v[1])}" for s, v in per.items())
            print(f"baseline {name}: {cells}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2, default=float))


if __name__ == "__main__":
    main()
