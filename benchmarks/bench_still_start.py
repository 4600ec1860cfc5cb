"""The still start of the correspondence network, pair by pair (``irfe.coarse_rerun_band``).

For every consecutive pair of the given drives, the shipped (or ``--weights``) network runs
its pair stage three ways on the same cached features:

* ``coarse``: the rule off (``coarse_rerun_band: None``): the main pass looks where the
  coarse pose (or, where the coarse check says so clearly, no motion) puts P's keypoints;
* ``still``: the main pass looks around P's keypoints themselves (no coarse pass);
* ``rule``: the network as shipped (the two above, the still start kept where the coarse
  check was close and its final pose explains clearly more upright keypoints).

Per pair it records the coarse check's two shares (the coarse pose's and no motion's, at
``irfe.coarse_check_radius``), each final pose's share at ``irfe.coarse_rerun_radius``, each
result's error against the ground truth, and which the rule kept. Per drive it prints the
mean and the largest per-pair translation error of each, the pairs off by more than 0.3 m,
and the share of pairs where the rule ran the second pass.

Example (the figures of ``benchmarks/results/DAY/still_start.md``)::

    python3 benchmarks/bench_still_start.py --data /work/data/fresh --sequences 61,64,67,70,68 \\
        --frames 200 --json still.json
    python3 benchmarks/bench_still_start.py --data /work/data/heldout_any --sequences 07,52,53,55,56 \\
        --frames 300 --json still_held.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

BAD = 0.3  # metres: a pair off by more than this is a gross error


def three_ways(model, fp, fq) -> tuple[dict, dict, dict]:
    """The pair stage of ``model`` on cached features: as shipped (the rule), from the coarse
    start alone (``coarse_rerun_band`` off) and from the still start alone (no coarse pass);
    the model's settings are put back afterwards."""
    stage, band = model.coarse, model.coarse.close_band
    rule = model.forward_features(fp, fq)
    try:
        stage.close_band = None
        coarse = model.forward_features(fp, fq)
        model.coarse = None
        still = model.forward_features(fp, fq)
    finally:
        stage.close_band, model.coarse = band, stage
    return rule, coarse, still


def run_drive(root: Path, seq: str, frames: int, weights: Path | None) -> list[dict]:
    import torch

    from eliot_lo.core.geometry import dual_quat_to_matrix, inverse, rotation_angle
    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.model.flow import CHECK_MAX_NZ, consensus
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor, shipped_weights

    net = EliotPredictor(EliotConfig(weights=weights or shipped_weights()))
    model = net.model
    if model.coarse is None or model.coarse.close_band is None:
        raise SystemExit("these weights have no coarse pass or no coarse_rerun_band")
    cfg = model.config.irfe
    data = KittiSequence(root, seq)
    gt = data.gt_poses
    n = min(frames, len(data))

    def pose(out) -> np.ndarray:
        return dual_quat_to_matrix(out["dq"].double().cpu().numpy())[0]

    def error(T, G) -> tuple[float, float]:
        E = inverse(G) @ T
        return float(np.linalg.norm(E[:3, 3])), float(np.degrees(rotation_angle(E[:3, :3])))

    rows = []
    fp = net.encode([net.prepare(data[0])])
    for k in range(1, n):
        fq = net.encode([net.prepare(data[k])])
        G = inverse(gt[k - 1]) @ gt[k]
        with torch.inference_mode():
            rule, coarse, still = three_ways(model, fp, fq)
        T_fit = dual_quat_to_matrix(coarse["dq_init"].double().cpu().numpy())[0]
        q = fq.points[..., :3].contiguous()
        upright = fp.normals[..., 2].abs() < CHECK_MAX_NZ

        def as_t(T):
            return torch.from_numpy(np.asarray(T))[None]

        moved, none = consensus(fp.xyz, q, [as_t(T_fit), as_t(np.eye(4))], cfg.coarse_check_radius, upright)
        s_coarse, s_still = consensus(fp.xyz, q, [as_t(pose(coarse)), as_t(pose(still))], cfg.coarse_rerun_radius,
                                      upright)  # fmt: skip
        rows.append({
            "pair": k, "motion_m": float(np.linalg.norm(G[:3, 3])),
            "check_coarse": float(moved), "check_still": float(none),
            "share_coarse": float(s_coarse), "share_still": float(s_still),
            "close": bool(rule["coarse_close"][0]), "kept_still": bool(rule["still_start"][0]),
            "error_coarse": error(pose(coarse), G), "error_still": error(pose(still), G),
            "error_rule": error(pose(rule), G),
        })  # fmt: skip
        fp = fq
    return rows


def summary(seq: str, rows: list[dict]) -> dict:
    out = {"drive": seq, "pairs": len(rows), "mean_motion_m": float(np.mean([r["motion_m"] for r in rows])),
           "close_share": float(np.mean([r["close"] for r in rows])),
           "still_kept": int(sum(r["kept_still"] for r in rows))}  # fmt: skip
    for name in ("coarse", "still", "rule"):
        e = np.array([r[f"error_{name}"][0] for r in rows])
        out[name] = {"mean_mm": float(e.mean() * 1000), "max_mm": float(e.max() * 1000), "bad": int((e > BAD).sum())}
    return out


def markdown(table: list[dict]) -> str:
    lines = ["| drive | motion m/pair | close | still kept | coarse start: mean / max mm, > 0.3 m | "
             "still start | the rule |", "|---|---:|---:|---:|---|---|---|"]  # fmt: skip
    for s in table:
        cells = [f"{s[n]['mean_mm']:.0f} / {s[n]['max_mm']:.0f}, {s[n]['bad']}" for n in ("coarse", "still", "rule")]
        lines.append(f"| {s['drive']} | {s['mean_motion_m']:.2f} | {100 * s['close_share']:.0f} % | "
                     f"{s['still_kept']} | " + " | ".join(cells) + " |")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="KITTI-layout root with ground truth")
    ap.add_argument("--sequences", required=True, help="comma-separated sequence ids")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None, help="per-pair rows and the summary")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    table, pairs = [], {}
    for seq in args.sequences.split(","):
        rows = run_drive(args.data, seq, args.frames, args.weights)
        pairs[seq] = rows
        table.append(summary(seq, rows))
        print(f"[{seq}] done", file=sys.stderr)
    print(markdown(table))
    if args.json:
        args.json.write_text(json.dumps({"summary": table, "pairs": pairs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
