"""Per-class point shares of a KITTI-layout root with SemanticKITTI labels, next to SemanticKITTI's.

For every sequence with a ``labels/`` folder (simulated with ``eliot simulate --labels``, or
real SemanticKITTI), reads every ``--step``-th scan of ``--frames`` and its ``.label`` file and
reports: the share of the points in each class, the structure share (every class but the
ground ones road, parking, sidewalk, other-ground, lane-marking, terrain, and but unlabeled /
outlier) over all points and within ``--within`` m (horizontal range), and the points per
scan. One column per sequence, one for all of them pooled, and SemanticKITTI's published
shares (``config/semantic-kitti.yaml``, ``content``).

    # any labelled KITTI root (real SemanticKITTI too)
    python3 benchmarks/sim_class_stats.py --root /data/semantic_kitti --sequences 00,05 --step 10
    # simulate a stretch of each of 00-10 with labels first (40 scans, every 5th frame), then count
    python3 benchmarks/sim_class_stats.py --root /tmp/sim_stats --simulate 00-10 --count 40 --step 5 \\
        --markdown stats.md --json stats.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

# SemanticKITTI's shares in percent (semantic-kitti.yaml "content")
SEMANTIC_KITTI_SHARES = {
    "road": 19.9, "sidewalk": 14.4, "terrain": 7.8, "parking": 1.5, "vegetation": 26.7,
    "building": 13.3, "fence": 7.2, "car": 4.1, "structure": 54.0,
}


def simulate_stretches(root: Path, sequences: list[str], count: int, step: int, azimuth_bins: int,
                       seed: int) -> dict[str, dict]:
    """Simulate ``count`` scans, every ``step``-th frame, from the middle of each KITTI
    trajectory, with labels (replacing what is there). Returns where each stretch starts and
    the world's zone kinds along it."""
    from eliot_lo.sim import SequenceSimulator, load_trajectory, simulate_sequence

    info = {}
    for seq in sequences:
        T_all, t_all = load_trajectory(seq)
        span = count * step
        start = max(0, (len(T_all) - span) // 2) // 100 * 100
        T, t = T_all[start : start + span : step], t_all[start : start + span : step]
        t0 = time.perf_counter()
        simulate_sequence(root, seq, T, t, azimuth_bins=azimuth_bins, seed=seed, labels=True, overwrite=True)
        world = SequenceSimulator(T, t, azimuth_bins=8, seed=seed).world
        zone = np.searchsorted(world.zone_bounds, world.route.s_frames, side="right") - 1
        kinds = sorted({world.zone_names[z] for z in zone})
        info[seq] = {"start": start, "step": step, "count": len(T), "zones": kinds}
        print(f"[sim] {seq}: frames {start}:{start + span}:{step} ({', '.join(kinds)}) "
              f"in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return info


def class_stats(root: Path, seq: str, frames: slice, within: float) -> dict:
    """Counts per SemanticKITTI class, structure counts overall / within ``within`` m, points."""
    from eliot_lo.io.kitti import KittiSequence, read_velodyne_bin
    from eliot_lo.io.labels import GROUND_IDS, read_scan_labels

    paths = KittiSequence(root, seq).scan_paths[frames]
    counts: dict[int, int] = {}
    n_points = n_struct = n_near = n_near_struct = 0
    for path in paths:
        points = read_velodyne_bin(path)
        semantic, _ = read_scan_labels(path)
        ids, c = np.unique(semantic, return_counts=True)
        for i, k in zip(ids.tolist(), c.tolist()):
            counts[i] = counts.get(i, 0) + k
        labelled = semantic > 1  # not unlabeled / outlier
        structure = labelled & ~np.isin(semantic, GROUND_IDS)
        near = np.hypot(points[:, 0], points[:, 1]) < within
        n_points += int(labelled.sum())
        n_struct += int(structure.sum())
        n_near += int((labelled & near).sum())
        n_near_struct += int((structure & near).sum())
    return {"scans": len(paths), "counts": counts, "labelled": n_points, "structure": n_struct,
            "near": n_near, "near_structure": n_near_struct,
            "points_total": sum(counts.values())}


def _shares(s: dict) -> dict[str, float]:
    from eliot_lo.io.labels import SEMANTIC_KITTI_NAMES

    total = max(s["labelled"], 1)
    out = {SEMANTIC_KITTI_NAMES.get(i, str(i)): 100.0 * c / total for i, c in s["counts"].items() if i > 1}
    out["structure"] = 100.0 * s["structure"] / total
    out["structure_within"] = 100.0 * s["near_structure"] / max(s["near"], 1)
    out["points_per_scan"] = s["points_total"] / max(s["scans"], 1)
    return out


def _pool(stats: list[dict]) -> dict:
    pooled = {"scans": 0, "counts": {}, "labelled": 0, "structure": 0, "near": 0, "near_structure": 0,
              "points_total": 0}
    for s in stats:
        for k in ("scans", "labelled", "structure", "near", "near_structure", "points_total"):
            pooled[k] += s[k]
        for i, c in s["counts"].items():
            pooled["counts"][i] = pooled["counts"].get(i, 0) + c
    return pooled


def markdown_table(shares: dict[str, dict[str, float]], within: float) -> str:
    """Rows: classes (largest pooled share first), then the structure shares and points per
    scan; columns: the sequences, all pooled, SemanticKITTI."""
    cols = list(shares)
    classes = sorted({k for s in shares.values() for k in s} - {"structure", "structure_within", "points_per_scan"},
                     key=lambda k: -shares["all"].get(k, 0.0))
    lines = ["| class (% of points) | " + " | ".join(cols) + " | SemanticKITTI |",
             "|---|" + "---:|" * (len(cols) + 1)]

    def row(name: str, key: str, fmt: str = "{:.1f}") -> str:
        ref = SEMANTIC_KITTI_SHARES.get(key)
        vals = [fmt.format(shares[c][key]) if key in shares[c] else "-" for c in cols]
        return f"| {name} | " + " | ".join(vals) + f" | {'' if ref is None else ref} |"

    lines += [row(k, k) for k in classes]
    lines.append(row("**structure (not ground)**", "structure"))
    lines.append(row(f"structure within {within:g} m", "structure_within"))
    lines.append(row("points per scan", "points_per_scan", "{:.0f}"))
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, required=True, help="KITTI-layout root with sequences/XX/labels")
    ap.add_argument("--sequences", default=None, help="e.g. 00,05 (default: every sequence with labels)")
    ap.add_argument("--frames", default=None, help="A:B of each sequence's scans (default: all)")
    ap.add_argument("--step", type=int, default=1, help="every N-th scan (with --simulate: every N-th frame)")
    ap.add_argument("--within", type=float, default=30.0, help="range of the near structure share (m)")
    ap.add_argument("--simulate", default=None, help="simulate these KITTI trajectories first, e.g. 00-10 or 00,07")
    ap.add_argument("--count", type=int, default=40, help="with --simulate: scans per stretch")
    ap.add_argument("--azimuth-bins", type=int, default=1024, help="with --simulate")
    ap.add_argument("--seed", type=int, default=0, help="with --simulate")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--markdown", type=Path, default=None)
    args = ap.parse_args(argv)

    from eliot_lo.errors import EliotError
    from eliot_lo.io.kitti import list_sequences

    def seq_list(spec: str) -> list[str]:
        if "-" in spec and "," not in spec:
            a, b = spec.split("-")
            return [f"{i:02d}" for i in range(int(a), int(b) + 1)]
        return [f"{int(s):02d}" if s.strip().isdigit() else s.strip() for s in spec.split(",") if s.strip()]

    try:
        info = {}
        if args.simulate:
            info = simulate_stretches(args.root, seq_list(args.simulate), args.count, args.step,
                                      args.azimuth_bins, args.seed)
        if args.sequences:
            sequences = seq_list(args.sequences)
        elif info:
            sequences = list(info)
        else:
            sequences = [s for s in list_sequences(args.root) if (args.root / "sequences" / s / "labels").is_dir()]
        if not sequences:
            raise EliotError("no sequence with a labels/ folder", path=args.root / "sequences")
        if args.frames:
            a, b = (int(x) if x else None for x in args.frames.split(":"))
        else:
            a = b = None
        frames = slice(a, b, 1 if info else args.step)  # a simulated stretch is already subsampled
        stats = {seq: class_stats(args.root, seq, frames, args.within) for seq in sequences}
    except EliotError as exc:
        print(f"sim_class_stats: error: {exc}", file=sys.stderr)
        return 2
    stats["all"] = _pool(list(stats.values()))
    shares = {seq: _shares(s) for seq, s in stats.items()}
    table = markdown_table(shares, args.within)
    print(table)
    if info:
        print("stretches: " + "; ".join(f"{s} {v['start']}:+{v['count'] * v['step']}:{v['step']} "
                                          f"({'/'.join(v['zones'])})" for s, v in info.items()))
    if args.markdown:
        args.markdown.write_text(table)
    if args.json:
        args.json.write_text(json.dumps({"shares": shares, "stretches": info, "within_m": args.within,
                                         "semantic_kitti": SEMANTIC_KITTI_SHARES}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
