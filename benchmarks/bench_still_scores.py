"""Other scores for the still start's choice, pair by pair: which one tells the right final pose?

For every consecutive pair of the given drives, the shipped (or ``--weights``) network's pair
stage runs from the coarse start (``coarse_rerun_band: None``) and from the still start (no
coarse pass), as in ``bench_still_start.py``, and each final pose is scored six ways against
Q's candidate points:

* ``up30`` / ``up15``: the share of P's upright keypoints within 0.3 / 0.15 m (``up30`` is the
  shipped rule's score, ``irfe.coarse_rerun_radius``);
* ``all30``: the share of all of P's keypoints within 0.3 m;
* ``pts30`` / ``pts15``: the share of P's candidate points within 0.3 / 0.15 m;
* ``cham``: the trimmed chamfer residual of P's candidate points, ``mean(min(d, 0.5)^2)``
  (m^2, lower is better; the measure of ``eliot_gicp`` and ``eliot_kiss``'s checks).

``--analyse`` prints, for the pairs whose coarse check was close (where the rule runs), what
each score would keep for several margins (shares: higher by more than the margin; ``cham``:
lower by more than that fraction): how many still-start poses it keeps, how many of those
are worse than the coarse start's by more than 1 cm, the pairs left more than 0.3 m off, and
the sum of the kept poses' translation errors. Example::

    python3 benchmarks/bench_still_scores.py --data /work/data/fresh \\
        --sequences 61,62,63,64,65,66,67,68,69,70,71,72,73,74,75,76,77,78 --frames 200 --json scores_fresh.json
    python3 benchmarks/bench_still_scores.py --analyse scores_fresh.json scores_held.json
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_still_start import three_ways  # noqa: E402

SCORES = (("up30", True), ("up15", True), ("all30", True), ("pts15", True), ("pts30", True), ("cham", False))
MARGINS = (0.0, 0.01, 0.02, 0.03, 0.05)


def run_drive(root: Path, seq: str, frames: int, weights: Path | None) -> list[dict]:
    import torch

    from eliot_lo.core.geometry import dual_quat_to_matrix, inverse, rotation_angle
    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.model.flow import CHECK_MAX_NZ, into_q
    from eliot_lo.model.sampling import gather_points, knn_query
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor, shipped_weights

    net = EliotPredictor(EliotConfig(weights=weights or shipped_weights()))
    model = net.model
    if model.coarse is None or model.coarse.close_band is None:
        raise SystemExit("these weights have no coarse pass or no coarse_rerun_band")
    data = KittiSequence(root, seq)
    gt = data.gt_poses

    def pose(out) -> np.ndarray:
        return dual_quat_to_matrix(out["dq"].double().cpu().numpy())[0]

    def error(T, G) -> list[float]:
        E = inverse(G) @ T
        return [float(np.linalg.norm(E[:3, 3])), float(np.degrees(rotation_angle(E[:3, :3])))]

    def distances(p, q, T):
        x = into_q(p, torch.from_numpy(T)[None]).to(q.dtype)
        return (gather_points(q, knn_query(q, x, 1))[:, :, 0] - x).norm(dim=-1)[0]

    rows = []
    fp = net.encode([net.prepare(data[0])])
    for k in range(1, min(frames, len(data))):
        fq = net.encode([net.prepare(data[k])])
        G = inverse(gt[k - 1]) @ gt[k]
        with torch.inference_mode():
            rule, coarse, still = three_ways(model, fp, fq)
            q, pts = fq.points[..., :3].contiguous(), fp.points[..., :3].contiguous()
            upright = (fp.normals[..., 2].abs() < CHECK_MAX_NZ)[0]
            row = {"pair": k, "motion": float(np.linalg.norm(G[:3, 3])), "close": bool(rule["coarse_close"][0]),
                   "kept_still": bool(rule["still_start"][0]), "err_coarse": error(pose(coarse), G),
                   "err_still": error(pose(still), G)}  # fmt: skip
            for name, T in (("coarse", pose(coarse)), ("still", pose(still))):
                dk, dp = distances(fp.xyz, q, T), distances(pts, q, T)
                row.update({f"up30_{name}": float((dk[upright] < 0.3).float().mean()),
                            f"up15_{name}": float((dk[upright] < 0.15).float().mean()),
                            f"all30_{name}": float((dk < 0.3).float().mean()),
                            f"pts15_{name}": float((dp < 0.15).float().mean()),
                            f"pts30_{name}": float((dp < 0.3).float().mean()),
                            f"cham_{name}": float(dp.clamp(max=0.5).pow(2).mean())})  # fmt: skip
        rows.append(row)
        fp = fq
    return rows


def analyse(rows: list[dict]) -> str:
    close = [r for r in rows if r["close"]]
    out = [f"{len(rows)} pairs, {len(close)} close; coarse start always: sum {sum(r['err_coarse'][0] for r in close):.2f} m, "
           f"{sum(r['err_coarse'][0] > 0.3 for r in close)} > 0.3 m; the better of the two every time: "
           f"{sum(min(r['err_coarse'][0], r['err_still'][0]) for r in close):.2f} m",
           "", "| score | margin | kept | of those worse | > 0.3 m | sum of errors, m |", "|---|---:|---:|---:|---:|---:|"]
    for score, higher in SCORES:
        for m in MARGINS:
            kept = worse = gross = 0
            total = 0.0
            for r in close:
                a, b = r[f"{score}_coarse"], r[f"{score}_still"]
                keep = b > a + m if higher else b < a * (1.0 - m) - 1e-12
                e = r["err_still"][0] if keep else r["err_coarse"][0]
                kept += keep
                worse += keep and r["err_still"][0] > r["err_coarse"][0] + 0.01
                gross += e > 0.3
                total += e
            out.append(f"| {score} | {m:.2f} | {kept} | {worse} | {gross} | {total:.2f} |")
    return "\n".join(out)


def _load(path: Path) -> dict:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        return json.load(f)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="KITTI-layout root with ground truth")
    ap.add_argument("--sequences", help="comma-separated sequence ids")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="the per-pair rows (gzipped where it ends in .gz)")
    ap.add_argument("--analyse", type=Path, nargs="+", default=None, help="per-pair JSON files to analyse")
    args = ap.parse_args()
    if args.analyse:
        for path in args.analyse:
            rows = [r for v in _load(path).values() for r in v]
            print(f"## {path.name}\n\n{analyse(rows)}\n")
        return
    if args.data is None or args.sequences is None:
        ap.error("--data and --sequences (or --analyse)")
    import torch

    torch.set_num_threads(args.threads)
    rows = {}
    for seq in (s.strip() for s in args.sequences.split(",") if s.strip()):
        rows[seq] = run_drive(args.data, seq, args.frames, args.weights)
        print(f"[{seq}] done", flush=True)
    if args.json:
        text = json.dumps(rows, separators=(",", ":"))
        if args.json.suffix == ".gz":
            with gzip.open(args.json, "wt") as f:
                f.write(text)
        else:
            args.json.write_text(text)
    print(analyse([r for v in rows.values() for r in v]))


if __name__ == "__main__":
    main()
