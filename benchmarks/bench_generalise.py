"""Does ELiOT hold on the scans people have? Sensors, speeds, distortion, a real pair, seeds.

Simulates (once; kept in ``--data``) held-out drives that no training preset uses, each
300 frames:

* ``07``-``10``: HDL-64 along the first frames of the real KITTI trajectories (08 from
  frame 100: see :data:`DRIVES`);
* ``21``, ``22``: HDL-64 random drives (seeds 101, 102);
* ``51``: HDL-32, ``52``: VLP-16, ``53``: OS-128 random drives (seeds 111-113);
* ``54``: HDL-64 with ``--motion-distortion --moving-vehicles`` (seed 114);
* ``55`` / ``56``: every 2nd / every 3rd scan of one HDL-64 random drive (seed 115).

``--suite fresh`` (run with ``--frames 200``): 18 more drives, two or three seeds each of
HDL-64, HDL-64 with distortion and moving vehicles, VLP-16, VLP-16 with both, HDL-32,
OS-128, and every 2nd / 3rd scan (:data:`FRESH`).

Runs ``--methods`` (default ``eliot,gicp,kiss_icp``) on all of them in one
:func:`eliot_lo.odometry.benchmark.run_benchmark` call (the code of ``eliot benchmark``):
t_rel % / r_rel deg/100 m per drive and the frame rate of each method in the same run.

``--pair DIR``: a folder of two scans (frame 0, frame 1) and ``T_target_source.txt`` (the
reference ``T_0_1``), e.g. ``tests/data/small_gicp_pair``: every method's error against the
reference, read as ``eliot odometry DIR`` reads it (default flags).

``--seeds N``: the per-pair error (mean translation error, mm, of consecutive pairs of drive
``21``'s first 100 frames) of ``eliot`` with ``seed`` 0..N-1 and its spread (max / min).

``--keypoints N``: the eliot method's ``keypoints`` setting (the shipped file's 1024 by
default; 512 is the count its tensors were trained with).

Example (the figures of the weights README)::

    python3 benchmarks/bench_generalise.py --data /tmp/heldout_any --pair tests/data/small_gicp_pair \\
        --seeds 10 --threads 1 --json benchmarks/results/DAY/generalise.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

#: sequence -> (trajectory, seed, simulator options, frame step, first frame). KITTI 08
#: starts at frame 100: over its first 100 frames the ground truth climbs up to 150 % (the
#: car nearly stands while its height drifts by 5 m), which no road and no height-field
#: ground can follow (``eliot simulate`` warns; the simulated sensor sees the ground from
#: below).
DRIVES = {
    "07": ("07", 0, {}, 1, 0), "08": ("08", 0, {}, 1, 100), "09": ("09", 0, {}, 1, 0),
    "10": ("10", 0, {}, 1, 0), "21": ("random", 101, {}, 1, 0), "22": ("random", 102, {}, 1, 0),
    "51": ("random", 111, {"sensor": "hdl32"}, 1, 0),
    "52": ("random", 112, {"sensor": "vlp16"}, 1, 0),
    "53": ("random", 113, {"sensor": "os128"}, 1, 0),
    "54": ("random", 114, {"motion_distortion": True, "moving_vehicles": True}, 1, 0),
    "55": ("random", 115, {}, 2, 0),
    "56": ("random", 115, {}, 3, 0),
}  # fmt: skip
#: The fresh suite (``--suite fresh``): several seeds of each case, none used by a training
#: preset or by the held-out drives above; run with ``--frames 200``.
FRESH = {
    "61": ("random", 7, {}, 1, 0), "62": ("random", 201, {}, 1, 0), "63": ("random", 202, {}, 1, 0),
    "64": ("random", 7, {"motion_distortion": True, "moving_vehicles": True}, 1, 0),
    "65": ("random", 203, {"motion_distortion": True, "moving_vehicles": True}, 1, 0),
    "66": ("random", 204, {"motion_distortion": True, "moving_vehicles": True}, 1, 0),
    "67": ("random", 7, {"sensor": "vlp16"}, 1, 0), "68": ("random", 205, {"sensor": "vlp16"}, 1, 0),
    "69": ("random", 206, {"sensor": "vlp16"}, 1, 0),
    "70": ("random", 7, {"sensor": "vlp16", "motion_distortion": True, "moving_vehicles": True}, 1, 0),
    "71": ("random", 207, {"sensor": "vlp16", "motion_distortion": True, "moving_vehicles": True}, 1, 0),
    "72": ("random", 214, {"sensor": "vlp16", "motion_distortion": True, "moving_vehicles": True}, 1, 0),
    "73": ("random", 209, {"sensor": "hdl32"}, 1, 0), "74": ("random", 210, {"sensor": "hdl32"}, 1, 0),
    "75": ("random", 211, {"sensor": "os128"}, 1, 0), "76": ("random", 212, {"sensor": "os128"}, 1, 0),
    "77": ("random", 213, {}, 2, 0), "78": ("random", 213, {}, 3, 0),
}  # fmt: skip
HELD = list(DRIVES)
DRIVES.update(FRESH)
LABELS = {"07": "HDL-64 07", "08": "HDL-64 08 (from frame 100)", "09": "HDL-64 09", "10": "HDL-64 10",
          "21": "HDL-64 random 101", "22": "HDL-64 random 102", "51": "HDL-32", "52": "VLP-16",
          "53": "OS-128", "54": "distortion + moving", "55": "every 2nd scan", "56": "every 3rd scan"}  # fmt: skip


def _label(opts: dict, step: int) -> str:
    name = {"vlp16": "VLP-16", "hdl32": "HDL-32", "os128": "OS-128"}.get(opts.get("sensor", ""), "HDL-64")
    if opts.get("motion_distortion"):
        name += " + distortion + moving"
    return name + {1: "", 2: ", every 2nd scan", 3: ", every 3rd scan"}[step]


LABELS.update({s: f"{_label(o, st)} (seed {sd})" for s, (_, sd, o, st, _) in FRESH.items()})
SUITES = {"held": HELD, "fresh": list(FRESH)}


def ensure(root: Path, seq: str, frames: int) -> None:
    """Simulate drive ``seq`` of :data:`DRIVES` into ``root`` unless it is there."""
    from eliot_lo.sim import load_trajectory, simulate_sequence

    velo = root / "sequences" / seq / "velodyne"
    made = root / "sequences" / seq / "drive.json"  # what was simulated there
    spec = json.dumps({"drive": DRIVES[seq], "frames": frames})
    if velo.is_dir() and len(list(velo.glob("*.bin"))) >= frames and made.is_file() and made.read_text() == spec:
        return
    traj, seed, opts, step, start = DRIVES[seq]
    T, t = load_trajectory(traj, frames=range(start, start + frames * step, step), seed=seed)
    print(f"[sim] {seq} ({LABELS[seq]}, {len(T)} frames)", file=sys.stderr)
    simulate_sequence(root, seq, T, t, seed=seed, overwrite=True, progress=False, **opts)
    made.write_text(spec)


def pair_errors(folder: Path, methods: list[str], weights: Path | None,
                keypoints: int | None = None) -> dict[str, dict[str, float]]:
    """Each method's translation (mm) and rotation (deg) error on a two-scan folder."""
    from eliot_lo.core.geometry import inverse, rotation_angle
    from eliot_lo.io.scans import ScanFolder
    from eliot_lo.odometry.registry import make_estimator

    ref = np.loadtxt(folder / "T_target_source.txt").reshape(4, 4)
    scans = ScanFolder(folder)
    out = {}
    for m in methods:
        est = make_estimator(m, **(learned_settings(weights, keypoints) if m.startswith("eliot") else {}))
        est.register_frame(scans[0])
        T = est.register_frame(scans[1])
        E = inverse(ref) @ T
        out[m] = {"t_mm": float(np.linalg.norm(E[:3, 3]) * 1000), "r_deg": float(np.degrees(rotation_angle(E[:3, :3])))}
    return out


def learned_settings(weights: Path | None, keypoints: int | None) -> dict:
    """The settings of the learned methods this script changes (none left out)."""
    return {k: v for k, v in (("weights", weights), ("keypoints", keypoints)) if v is not None}


def seed_spread(root: Path, seq: str, seeds: int, weights: Path | None, frames: int = 100,
                keypoints: int | None = None) -> dict:
    """Mean per-pair translation error (mm) of ``eliot`` for seeds 0..seeds-1 on ``seq``."""
    from eliot_lo.core.geometry import inverse, relative
    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.odometry.registry import make_estimator

    seqd = KittiSequence(root, seq)
    gt = seqd.gt_poses
    scans = [seqd[k] for k in range(frames)]
    per = []
    for s in range(seeds):
        est = make_estimator("eliot", seed=s, **learned_settings(weights, keypoints))
        poses = [est.register_frame(x) for x in scans]
        err = [np.linalg.norm((inverse(relative(gt[k], gt[k + 1])) @ relative(poses[k], poses[k + 1]))[:3, 3])
               for k in range(frames - 1)]  # fmt: skip
        per.append(float(np.mean(err) * 1000))
    return {"mean_mm": per, "spread": max(per) / min(per)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="KITTI-layout root for the held-out drives")
    ap.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--suite", choices=sorted(SUITES), default="held", help="which drives (default: held)")
    ap.add_argument("--drives", default=None, help="comma-separated drive ids (default: the suite's)")
    ap.add_argument("--methods", default="eliot,gicp,kiss_icp")
    ap.add_argument("--pair", type=Path, default=None, help="two-scan folder with T_target_source.txt")
    ap.add_argument("--seeds", type=int, default=0, help="seed-spread check over this many seeds")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--keypoints", type=int, default=None,
                    help="the eliot method's keypoints setting (default: the weights' own)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    import torch

    from eliot_lo.odometry.benchmark import run_benchmark
    from eliot_lo.odometry.registry import RunFlags

    from eliot_lo.odometry.learned import shipped_weights

    torch.set_num_threads(args.threads)
    args.weights = args.weights or shipped_weights()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    seqs = SUITES[args.suite] if args.drives is None else [s.strip() for s in args.drives.split(",") if s.strip()]
    results: dict = {"command": " ".join(sys.argv)}
    if seqs:
        for s in seqs:
            ensure(args.data, s, args.frames)
        options = None if args.keypoints is None else {"eliot": {"keypoints": args.keypoints}}
        table = run_benchmark(args.data, seqs, methods, progress=False, method_options=options,
                              flags=RunFlags(weights=args.weights, threads=args.threads))
        print("\n" + "; ".join(f"{s}: {LABELS[s]}" for s in seqs))
        print(table.to_markdown())
        results["table"] = table.to_dict()
    if args.pair is not None:
        results["pair"] = pair_errors(args.pair, methods, args.weights, args.keypoints)
        for m, e in results["pair"].items():
            print(f"pair {args.pair.name} {m}: {e['t_mm']:.1f} mm, {e['r_deg']:.3f} deg")
    if args.seeds:
        ensure(args.data, "21", args.frames)
        results["seeds"] = seed_spread(args.data, "21", args.seeds, args.weights, keypoints=args.keypoints)
        r = results["seeds"]
        print(f"seeds 0-{args.seeds - 1}: mean per-pair error {min(r['mean_mm']):.1f}-{max(r['mean_mm']):.1f} mm, "
              f"spread {r['spread']:.3f}x")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2, default=float))


if __name__ == "__main__":
    main()
