"""eliot_kiss against the classic rows, on held-out and hard simulated drives; and the
per-frame diagnostics of its two-start rule.

Simulates (once; kept in ``--data``) drives that no training preset uses, built with the
helpers of ``bench_eliot_register.py`` where it has them:

* ``07``, ``08``, ``09``, ``10``: the first ``--frames`` frames of the KITTI trajectories;
* ``21``, ``22``: random drives, seeds 101 and 102;
* ``31``: hard stops and sharp turns (seed 103, braking up to 8 m/s^2, 6 m/s^2 lateral);
* ``43``: 07 with dropped scans (gaps of 1 to 3 frames at random); ``46``: ``31`` with
  dropped scans;
* ``52``, ``53``: every 2nd and every 3rd scan of the random drive ``21``;
* ``61``: the random drive ``21`` seen by a VLP-16 (16 beams);
* ``71``: a fast 10 Hz drive (up to 30 m/s, seed 104) at 5 Hz: every 2nd scan.

``table`` mode runs ``gicp``, ``kiss_icp``, ``eliot``, ``eliot_gicp`` and ``eliot_kiss`` in
one :func:`eliot_lo.odometry.benchmark.run_benchmark` (the code of ``eliot benchmark``)
and prints / saves one table: t_rel % / r_rel deg/100 m per drive and Hz, and eliot_kiss
against the better of gicp and kiss_icp on each drive (within 5 %; strictly better on
:data:`STRICT`, the dropped-scan and VLP-16 drives).

``merge`` mode makes the one table of several ``table`` runs' JSON files (the drives split
over runs that share the machine; each run has every method on its drives).

``cpu`` mode: the CPU ms per frame of kiss_icp and eliot_kiss (refinement off and on, and with
``--options``), all threads with the network's worker process, the main thread, and the worker,
on each drive (:func:`cpu_rows`).

``frames`` mode replays ``eliot_kiss`` on drives and writes one row per frame (JSON lines):
the network's and the constant-velocity prediction, the KISS-ICP result from each start,
each result's residual against the map, which start was kept, each one's error against
the ground-truth motion, how far KISS-ICP moved from its own start, and the CPU time of each
registration (the calling thread's, ms). Both starts are registered on every frame there, so
the rule's threshold can be read off the rows.

Example (the figures of ``benchmarks/results/2026-12-18-cpu2``: the drives split over four
runs that shared the machine, 150 frames each, then one table)::

    nice -n 15 python3 benchmarks/bench_eliot_kiss.py table --data /work/data/heldout_kiss \
        --sequences 07,08,09 --max-frames 150 --threads 1 --results runs/a --json table_a.json
    ...  # 10,21,22 -> b; 31,43,46 -> c; 52,53,61,71 -> d
    python3 benchmarks/bench_eliot_kiss.py merge --data /work/data/heldout_kiss \
        --merge runs/a,runs/b,runs/c,runs/d --markdown eliot_kiss.md
    nice -n 15 python3 benchmarks/bench_eliot_kiss.py frames --data /work/data/heldout_kiss \
        --sequences 43 --max-frames 150 --out frames.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_eliot_register import HELDOUT, _dropped, _hard_drive, ensure  # noqa: E402

#: seq -> what it is; the specs of bench_eliot_register.ensure, and this script's own
DRIVES = {
    "07": HELDOUT["07"], "08": HELDOUT["08"], "09": HELDOUT["09"], "10": HELDOUT["10"],
    "21": HELDOUT["21"], "22": HELDOUT["22"],
    "31": "hard", "43": "07/drop", "46": "hard/drop",
    "52": "random101/2", "53": "random101/3", "61": "random101/vlp16", "71": "fast/2",
}  # fmt: skip
#: run in this order (the comparison the table is for first), shown in :data:`SHOWN`'s
METHODS = ("eliot_kiss", "kiss_icp", "gicp", "eliot_gicp", "eliot")
SHOWN = ("gicp", "kiss_icp", "eliot", "eliot_gicp", "eliot_kiss")
#: the drive at 5 Hz: a random drive at 10 Hz with a top speed of 30 m/s (108 km/h)
FAST = dict(seed=104, max_speed=30.0, max_accel=3.0)


def _own(spec: str, frames: int):
    """``(T_world_lidar, times, seed, sensor)`` of a drive that bench_eliot_register lacks."""
    from eliot_lo.sim import load_trajectory
    from eliot_lo.sim.trajectory import random_drive

    if spec == "random101/vlp16":
        T, t = load_trajectory("random", frames=range(frames), seed=101)
        return T, t, 101, "vlp16"
    if spec.startswith("random101/"):  # every STEP-th scan of the random drive 21
        step = int(spec.split("/")[1])
        T, t = load_trajectory("random", frames=range(0, step * frames, step), seed=101)
        return T, t, 101, "hdl64"
    if spec == "fast/2":
        T, t = random_drive(2 * frames, **FAST)
        return T[::2], t[::2], FAST["seed"], "hdl64"
    raise ValueError(spec)


def simulate(root: Path, seqs: list[str], frames: int) -> None:
    """Simulate the drives ``seqs`` of :data:`DRIVES` that ``root`` does not hold yet."""
    from eliot_lo.sim import simulate_sequence

    for seq in seqs:
        spec = DRIVES[seq]
        if isinstance(spec, tuple) or spec in ("hard", "07/drop", "hard/drop"):
            ensure(root, seq, spec, frames)
            continue
        velo = root / "sequences" / seq / "velodyne"
        if velo.is_dir() and len(list(velo.glob("*.bin"))) >= 2:
            continue
        T, t, seed, sensor = _own(spec, frames)
        print(f"[sim] {seq} ({spec}, {len(T)} frames)", file=sys.stderr)
        simulate_sequence(root, seq, T, t, sensor=sensor, seed=seed, overwrite=True)


def _motion_error(T_prev: np.ndarray, T: np.ndarray, G_prev: np.ndarray, G: np.ndarray) -> list[float]:
    """``[m, deg]`` between the estimated motion ``inv(T_prev) @ T`` and the true one."""
    from eliot_lo.core.geometry import inverse

    return _apart(inverse(G_prev) @ G, inverse(T_prev) @ T)


def _apart(A: np.ndarray, B: np.ndarray) -> list[float]:
    """``[m, deg]`` of ``inv(A) @ B``."""
    from eliot_lo.core.geometry import inverse, rotation_angle

    D = inverse(A) @ B
    return [float(np.linalg.norm(D[:3, 3])), float(np.degrees(rotation_angle(D)))]


def frame_rows(root: Path, seq: str, weights: Path, options: dict, max_frames: int | None = None) -> list[dict]:
    """One row per frame of ``eliot_kiss`` on ``seq``, both starts registered on every frame
    after the first two (``EliotKissEstimator.diagnostics``); the run's poses are those of
    the plain rule (diagnostics only adds the registrations and residuals it would skip)."""
    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.odometry import make_estimator

    ds = KittiSequence(root, seq)
    gt = ds.gt_poses
    est = make_estimator("eliot_kiss", weights=weights, **options)
    est.diagnostics = True
    ms: list[float] = []  # this frame's KISS-ICP registrations, CPU ms of the calling thread each
    align = est._align

    def timed_align(source, T_start, sigma):
        t = time.thread_time()
        out = align(source, T_start, sigma)
        ms.append(1e3 * (time.thread_time() - t))
        return out

    est._align = timed_align
    rows = []
    for k in range(len(ds) if max_frames is None else min(max_frames, len(ds))):
        ms.clear()
        est.register_frame(ds[k], float(ds.timestamps[k]))
        info = est.last_result
        if k == 0 or info.get("T_net") is None:
            continue
        P, G = est.poses[-2], gt[k - 1]
        row = {"seq": seq, "frame": k, "start": info["start"], "sigma": info["sigma"],
               "step_m": float(np.linalg.norm((np.linalg.inv(G) @ gt[k])[:3, 3]))}  # fmt: skip
        row["pred_apart"] = _apart(info["T_cv"], info["T_net"])
        row["err_pred_cv"] = _motion_error(P, info["T_cv"], G, gt[k])
        row["err_pred_net"] = _motion_error(P, info["T_net"], G, gt[k])
        if "R_cv" in info:
            row["err_cv"] = _motion_error(P, info["R_cv"], G, gt[k])
            row["err_net"] = _motion_error(P, info["R_net"], G, gt[k])
            row["result_apart"] = _apart(info["R_cv"], info["R_net"])
            row["net_to_result_cv"] = _apart(info["R_cv"], info["T_net"])  # the network's start from KISS-ICP's result
            row["cv_to_result_cv"] = _apart(info["T_cv"], info["R_cv"])  # how far KISS-ICP moved from its own start
            row["residual_cv"], row["residual_net"] = info["residual_cv"], info["residual_net"]
            row["align_ms_cv"], row["align_ms_net"] = ms[0], ms[1]  # R_cv first, then R_net (_register, _choose)
        row["err_kept"] = _motion_error(P, est.poses[-1], G, gt[k])
        rows.append(row)
    return rows


def summarise(rows: list[dict]) -> str:
    """Per drive: the starts kept, and on the frames registered from two different minima,
    how often the residual's choice is the one with the lower ground-truth error."""
    out = ["| drive | frames | agree | confirm (cv / network credited) | both (cv / network credited) | network | constant_velocity | two minima: rule right / wrong | max kept error m | KISS-ICP CPU ms from the cv / network start |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for seq in dict.fromkeys(r["seq"] for r in rows):
        rs = [r for r in rows if r["seq"] == seq]
        n = {k: sum(r["start"] == k for r in rs)
             for k in ("agree", "confirm", "confirm_network", "both", "both_network", "network", "constant_velocity")}
        two = [r for r in rs if r["start"] in ("network", "constant_velocity")]
        right = sum((r["err_net"][0] <= r["err_cv"][0]) == (r["start"] == "network") for r in two)
        worst = max(r["err_kept"][0] for r in rs)
        both = [r for r in rs if "align_ms_cv" in r]
        cost = (f"{np.mean([r['align_ms_cv'] for r in both]):.1f} / {np.mean([r['align_ms_net'] for r in both]):.1f}"
                if both else "-")  # fmt: skip
        out.append(f"| {seq} | {len(rs)} | {n['agree']} | {n['confirm']} / {n['confirm_network']} | {n['both']} / {n['both_network']} | {n['network']} | {n['constant_velocity']} "
                   f"| {right} / {len(two) - right} | {worst:.3f} | {cost} |")  # fmt: skip
    return "\n".join(out) + "\n"


#: the drives where eliot_kiss must beat both classic rows, not only match the better one
STRICT = ("43", "61")


def table(root: Path, seqs: list[str], weights: Path, threads: int, max_frames: int | None, out_dir: Path | None = None,
          methods: tuple[str, ...] = METHODS, options: dict | None = None):  # fmt: skip
    """One :func:`run_benchmark` of ``methods`` (a subset of :data:`METHODS`) on ``seqs``
    (each run's results folder under ``out_dir`` when given, written as soon as it
    finished); ``options``: eliot_kiss's settings."""
    from eliot_lo.odometry.benchmark import run_benchmark
    from eliot_lo.odometry.registry import RunFlags

    return run_benchmark(root, seqs, list(methods), method_options={"eliot_kiss": options} if options else None,
                         flags=RunFlags(weights=weights, threads=threads), max_frames=max_frames, progress=False,
                         out_dir=out_dir, overwrite=True)  # fmt: skip


def _process_cpu(pid: int) -> float:
    """CPU seconds (user + system) of process ``pid`` so far (Linux ``/proc``)."""
    import os

    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_rows(root: Path, seqs: list[str], weights: Path, max_frames: int | None, options: dict | None = None) -> str:
    """Per drive, the CPU ms per frame of kiss_icp, of eliot_kiss without its refinement, of
    eliot_kiss, and of eliot_kiss with ``options``, after the first frame, the frames handed
    over ``batch_size`` at a time as a benchmark run does: all threads of this process plus
    the network's worker process (``overlap='process'``), and the main thread alone. On a
    shared machine, where the wall time is the other jobs', a measure of the work each does:
    on two cores the rate cannot exceed 2000 / total Hz."""
    import time

    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.odometry import make_estimator

    runs = [("kiss_icp", {}), ("eliot_kiss, refine off", {"weights": weights, "refine": {"enabled": False}}),
            ("eliot_kiss", {"weights": weights})]  # fmt: skip
    if options:
        runs.append((f"eliot_kiss, {json.dumps(options)}", {"weights": weights, **options}))
    out = ["| drive | " + " | ".join(name for name, _ in runs) + " |", "|---|" + "---:|" * len(runs)]
    for seq in seqs:
        ds = KittiSequence(root, seq)
        scans = [ds[k] for k in range(len(ds) if max_frames is None else min(max_frames, len(ds)))]
        cells = []
        for name, opts in runs:
            est = make_estimator(name.split(",")[0], **opts)
            est.register_frame(scans[0], 0.0)
            worker = getattr(getattr(est, "_process", None), "_process", None)
            cpu, main = time.process_time(), time.thread_time()
            net = _process_cpu(worker.pid) if worker is not None else 0.0
            for k in range(1, len(scans), est.batch_size):
                ks = range(k, min(len(scans), k + est.batch_size))
                est.register_many([scans[j] for j in ks], [0.1 * j for j in ks])
            n = len(scans) - 1
            net = _process_cpu(worker.pid) - net if worker is not None else 0.0
            total = time.process_time() - cpu + net
            cells.append(f"{1e3 * total / n:.0f} (main {1e3 * (time.thread_time() - main) / n:.0f}"
                         + (f", network {1e3 * net / n:.0f})" if worker is not None else ")"))
            del est  # its worker process ends with it
        out.append(f"| {seq} {DRIVES.get(seq, '')} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def from_folders(root: Path) -> dict:
    """A run in the layout of ``BenchmarkReport.to_dict()`` from its results folders
    ``root/METHOD/SEQ/metrics.json`` (for a run that had not finished: what it finished)."""
    seqs = sorted({d.name for m in METHODS if (root / m).is_dir() for d in (root / m).iterdir()})
    per, summary = {}, {}
    for m in METHODS:
        per[m], ms, frames = {}, 0.0, 0
        for s in seqs:
            f = root / m / s / "metrics.json"
            js = json.loads(f.read_text()) if f.is_file() else {}
            per[m][s] = {k: js.get("summary", {}).get(k) for k in ("t_rel", "r_rel", "ate_rmse")}
            if js:
                ms += js["timing"]["total_s"] * 1000.0
                frames += js["frames"] - len(js["skipped_frames"])
        summary[m] = {"hz": 1000.0 * frames / ms if ms > 0 else float("nan")}
    return {"sequences": seqs, "per_sequence": per, "summary": summary}


def markdown(runs: list[dict]) -> str:
    """One table of the runs (``BenchmarkReport.to_dict()`` each): a row per drive, the
    must-show verdict, and each run's Hz (every method of a run shared its machine time)."""
    head = "| drive | " + " | ".join(SHOWN) + " | eliot_kiss vs the better of gicp / kiss_icp |"
    lines = [head, "|---|" + "---:|" * len(SHOWN) + "---|"]
    for run in runs:
        for s in run["sequences"]:
            r = {m: run["per_sequence"].get(m, {}).get(s, {}) for m in SHOWN}  # a method not run: {}
            cells = []
            for m in SHOWN:
                t, rr, ate = r[m].get("t_rel"), r[m].get("r_rel"), r[m].get("ate_rmse")
                if t is not None and np.isfinite(t):
                    cells.append(f"{t:.2f} / {rr:.2f}")
                else:  # no 100 m segment: the ATE after SE(3) alignment
                    cells.append("-" if ate is None else f"ATE {ate:.3f} m")
            lines.append(f"| {s} {DRIVES.get(s, '')} | " + " | ".join(cells) + f" | {_verdict(r, s)} |")
    for run in runs:
        hz = [run["summary"].get(m, {}).get("hz", float("nan")) for m in SHOWN]
        lines.append(f"| Hz, drives {','.join(run['sequences'])} | " + " | ".join(f"{h:.1f}" for h in hz) + " | |")
        lines.append("| ms per frame | " + " | ".join(f"{1000.0 / h:.0f}" for h in hz) + " | |")
    return "\n".join(lines) + "\n"


def _finite(r: dict, keys: tuple[str, ...]) -> bool:
    return all(r[m].get(k) is not None and np.isfinite(r[m][k]) for m in ("gicp", "kiss_icp", "eliot_kiss") for k in keys)


def _verdict(r: dict, seq: str) -> str:
    """Whether eliot_kiss is within 5 % of the better classic row (t_rel and r_rel), and on
    :data:`STRICT` drives strictly better than both; on a drive too short for t_rel, the
    same by the ATE."""
    if not _finite(r, ("t_rel", "r_rel")):
        if not _finite(r, ("ate_rmse",)):
            return "n/a"
        best, ate = min(r["gicp"]["ate_rmse"], r["kiss_icp"]["ate_rmse"]), r["eliot_kiss"]["ate_rmse"]
        ok = ate < best if seq in STRICT else ate <= 1.05 * best
        words = ("better", "NOT better") if seq in STRICT else ("ok", "MISS")
        return f"{words[0] if ok else words[1]} (ATE {ate / best:.2f}x)"
    best_t = min(r["gicp"]["t_rel"], r["kiss_icp"]["t_rel"])
    best_r = min(r["gicp"]["r_rel"], r["kiss_icp"]["r_rel"])
    t, rr = r["eliot_kiss"]["t_rel"], r["eliot_kiss"]["r_rel"]
    if seq in STRICT:
        ok = t < best_t and rr < best_r
        return f"{'better' if ok else 'NOT better'} ({t / best_t:.2f}x / {rr / best_r:.2f}x)"
    ok = t <= 1.05 * best_t and rr <= 1.05 * best_r
    return f"{'ok' if ok else 'MISS'} ({t / best_t:.2f}x / {rr / best_r:.2f}x)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["simulate", "table", "frames", "merge", "cpu"])
    ap.add_argument("--data", type=Path, required=True, help="KITTI-layout root of the drives")
    ap.add_argument("--sequences", default=",".join(DRIVES))
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--threads", type=int, default=1, help="torch and ray-casting threads")
    ap.add_argument("--weights", type=Path, default=None, help="ELiOT weights (default: the shipped ones)")
    ap.add_argument("--options", default="{}", help="frames, table and cpu mode: eliot_kiss settings as JSON")
    ap.add_argument("--methods", default=",".join(METHODS),
                    help="table mode: the methods to run (the table shows '-' for the others)")
    ap.add_argument("--max-frames", type=int, default=None, help="the first N frames of each drive")
    ap.add_argument("--out", type=Path, default=None, help="frames mode: the rows as JSON lines")
    ap.add_argument("--json", type=Path, default=None, help="table mode: everything as JSON")
    ap.add_argument("--results", type=Path, default=None, help="table mode: every run's results folder, METHOD/SEQ")
    ap.add_argument("--markdown", type=Path, default=None, help="table / merge / cpu mode: the table")
    ap.add_argument("--merge", default="", help="merge mode: the JSON files (or --results folders) of table runs, comma-separated")
    args = ap.parse_args()

    from eliot_lo.sim.raycast import set_default_threads

    set_default_threads(args.threads)
    seqs = [s.strip() for s in args.sequences.split(",") if s.strip()]
    if args.mode != "merge":
        simulate(args.data, seqs, args.frames)
    if args.mode == "simulate":
        return
    import torch

    from eliot_lo.odometry.learned import shipped_weights

    torch.set_num_threads(args.threads)
    weights = args.weights or shipped_weights()
    cmd = "python3 benchmarks/bench_eliot_kiss.py " + " ".join(sys.argv[1:])
    if args.mode == "cpu":
        md = cpu_rows(args.data, seqs, weights, args.max_frames, json.loads(args.options))
        print(md)
        if args.markdown is not None:
            args.markdown.write_text(f"Command: `{cmd}`\n\nCPU ms per frame: all threads and the network's process "
                                     f"(the main thread; the network's process).\n\n{md}")
        return
    if args.mode == "frames":
        rows = []
        for seq in seqs:
            rows += frame_rows(args.data, seq, weights, json.loads(args.options), args.max_frames)
            print(f"[frames] {seq}: {sum(r['seq'] == seq for r in rows)} rows", file=sys.stderr)
        if args.out is not None:
            args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
        print(summarise(rows))
        return
    if args.mode == "merge":
        runs = [from_folders(Path(f)) if Path(f).is_dir() else json.loads(Path(f).read_text())
                for f in args.merge.split(",")]  # fmt: skip
        md = markdown(runs)
    else:
        methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
        if unknown := set(methods) - set(METHODS):
            ap.error(f"--methods: not a method of the table: {', '.join(sorted(unknown))}")
        report = table(args.data, seqs, weights, args.threads, args.max_frames, args.results,
                       methods, json.loads(args.options))  # fmt: skip
        md = markdown([report.to_dict()])
        if args.json is not None:
            report.save_json(args.json)
    print(md)
    if args.markdown is not None:
        args.markdown.write_text(f"Command: `{cmd}`\n\nt_rel % / r_rel deg/100 m per drive; Hz over the drives of each run.\n\n{md}")


if __name__ == "__main__":
    main()
