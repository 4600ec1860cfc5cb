"""``eliot evaluate GT EST``: the KITTI devkit metric (t_rel, r_rel), ATE and RPE.

GT and EST are each a KITTI poses file or a folder of ``XX.txt`` (a KITTI root with a
``poses/`` folder is accepted for GT). EST may also be a results folder of ``eliot
odometry`` (``poses_kitti.txt`` + ``config.yaml``: the sequence id, the first frame and the
frame of the poses come from the config), or a folder of such folders (``eliot benchmark
--out OUT``: ``OUT/METHOD`` holds one per sequence). With two folders every sequence that
has both is evaluated (the devkit skips results without ground truth); ``--sequences``
picks ids and makes a missing one an error.

An estimate shorter than its ground truth (a ``--max-frames`` or ``--frames A:B`` run) is
scored on the frames it covers, and the output says so: a results folder (or its
``poses_kitti.txt``) says where it starts; for a plain poses file the user says it with
``--frames A:B`` (B - A poses), else it is an error, as is a longer one. ``--json`` and
``--plots`` are written like every command's outputs: all of them at the end, or none. The ATE is without alignment unless
``--align se3|sim3`` (``eliot odometry`` reports it after SE(3) alignment); the table says
which.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer


class Align(str, Enum):
    none = "none"
    se3 = "se3"
    sim3 = "sim3"


class Frame(str, Enum):
    camera = "camera"
    lidar = "lidar"


def evaluate(
    gt: Annotated[Path, typer.Argument(help="Ground truth: KITTI poses file or folder of XX.txt.")],
    est: Annotated[Path, typer.Argument(help="Estimate: KITTI poses file or folder of XX.txt.")],
    sequences: Annotated[
        str | None, typer.Option("--sequences", "-s", help="Comma-separated sequence ids, e.g. 07,08.")
    ] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the results as JSON here.")] = None,
    plots: Annotated[Path | None, typer.Option("--plots", help="Write PNG plots into this folder.")] = None,
    align: Annotated[Align, typer.Option("--align", help="Alignment before the ATE.")] = Align.none,
    frame: Annotated[
        Frame, typer.Option("--frame", help="Frame of the poses, for the top-view plane (camera: x-z, lidar: x-y).")
    ] = Frame.camera,
    segments: Annotated[bool, typer.Option("--segments", help="Include per-segment errors in the JSON.")] = False,
    frames: Annotated[
        str | None, typer.Option("--frames", "-f", help="Ground-truth frames A:B of a shorter EST file (B exclusive).")
    ] = None,
) -> int:
    """Evaluate odometry against ground truth exactly like the KITTI devkit (t_rel %, r_rel deg/100 m)."""
    import json

    from eliot_lo.io.paths import check_output_dir, check_output_file
    from eliot_lo.core.metrics import find_invalid_pose, kitti_evaluate
    from eliot_lo.errors import EliotError
    from eliot_lo.io.atomic import Staging, atomic_write_text
    from eliot_lo.io.kitti import read_poses

    check_output_file(json_path, "--json", inputs=[gt, est])
    check_output_dir(plots, "--plots", inputs=[gt, est])
    ids = _parse_ids(sequences)
    pairs_paths, skipped = _resolve_pairs(gt, est, ids)
    if plots is not None:  # every figure's path, before any work
        for name in _plot_names(pairs_paths):
            check_output_file(plots / name, "--plots")
    pairs, notes, inputs = {}, [], {}
    for sid, (gt_file, est_file) in pairs_paths.items():
        (G, gt_lines), (P, est_lines) = (read_poses(f, return_lines=True) for f in (gt_file, est_file.path))
        for poses, lines, path in ((G, gt_lines, gt_file), (P, est_lines, est_file.path)):
            bad = find_invalid_pose(poses)
            if bad is not None:
                raise EliotError(f"pose {bad[1]}", path=path, line=int(lines[bad[0]]))
        first, n = _first_frame(est_file, len(P), len(G), frames)
        if first + n > len(G):
            raise EliotError(
                f"{n} poses from frame {first}, but ground truth {gt_file} has {len(G)}: the estimate is longer",
                path=est_file.path,
            )
        if (first, n) != (0, len(G)):
            where = "the common prefix" if first == 0 else "where the run started"
            notes.append(
                f"sequence {sid}: the estimate has {n} of the {len(G)} ground-truth poses: "
                f"scored frames {first}-{first + n - 1} ({where})"
            )
        if est_file.frame == "lidar":
            notes.append(f"sequence {sid}: the estimate is in the LiDAR frame (no calibration was known to the run)")
        pairs[sid] = (G[first : first + n], P)
        inputs[sid] = {"gt": str(gt_file), "est": str(est_file.path), "frames": [first, first + n], "gt_poses": len(G)}
    report = kitti_evaluate(pairs, align=None if align is Align.none else align.value)

    _print_table(report, skipped, notes)
    with Staging() as staged:  # the JSON and the figures appear together, or none of them
        if json_path is not None:
            data = report.to_dict(segments=segments)
            data["inputs"] = inputs
            data["notes"] = notes
            atomic_write_text(staged.file(json_path), json.dumps(data, indent=2, allow_nan=False) + "\n")
        if plots is not None:
            from eliot_lo.plots import plot_error_curves, plot_trajectory

            folder = staged.folder(plots)
            plane = "xz" if frame is Frame.camera else "xy"
            for sid, (G, P) in pairs.items():
                plot_trajectory(G, P, folder / f"{sid}_path.png", plane=plane, title=f"Sequence {sid}")
                plot_error_curves(report.sequences[sid].errors, folder / f"{sid}_errors.png", title=f"Sequence {sid}")
            plot_error_curves(report.pooled, folder / "avg_errors.png", title="All sequences")
        staged.commit()
    return 0


def _plot_names(pairs_paths: dict) -> list[str]:
    """The files ``--plots`` writes (per sequence: path and errors; the pooled errors)."""
    return [f"{sid}_{kind}.png" for sid in pairs_paths for kind in ("path", "errors")] + ["avg_errors.png"]


def _first_frame(est: _Estimate, n: int, n_gt: int, frames: str | None) -> tuple[int, int]:
    """``(first ground-truth frame, poses)`` of an estimate of ``n`` poses (see the module docs)."""
    from eliot_lo.cli._options import frame_range
    from eliot_lo.errors import EliotError

    if frames is None:
        if n < n_gt and not est.from_results:
            raise EliotError(
                f"{n} poses for {n_gt} ground-truth poses: give the frames they are with --frames A:B "
                "(a results folder of eliot odometry says it itself)",
                path=est.path,
            )
        return est.first_frame, n
    selection = frame_range(frames, n_gt)
    if len(selection) != n:
        raise EliotError(f"--frames {frames} are {len(selection)} frames, the estimate has {n} poses", path=est.path)
    return selection.start, n


def _parse_ids(text: str | None) -> list[str] | None:
    from eliot_lo.errors import EliotError
    from eliot_lo.io.kitti import sequence_name

    if text is None:
        return None
    ids = [sequence_name(t) for t in text.split(",") if t.strip()]
    if not ids:
        raise EliotError(f"--sequences: no sequence id in {text!r}")
    return ids


@dataclass(frozen=True)
class _Estimate:
    """An estimate's poses file, the dataset frame of its first pose, and its frame (if known)."""

    path: Path
    first_frame: int = 0
    frame: str | None = None
    from_results: bool = False  # a results folder's: first_frame is known


def _results_folder(folder: Path) -> tuple[str, _Estimate] | None:
    """``(sequence id, estimate)`` of an ``eliot odometry`` results folder
    (:func:`eliot_lo.odometry.results.read_results`), else ``None``."""
    from eliot_lo.io.kitti import sequence_name
    from eliot_lo.odometry.results import read_results

    found = read_results(folder)
    if found is None:
        return None
    return sequence_name(found.sequence), _Estimate(found.poses_kitti, found.first_frame, found.kitti_frame, from_results=True)


def _estimate_files(folder: Path) -> dict[str, _Estimate]:
    """``{sequence id: estimate}`` of an EST folder: a results folder, a folder of results
    folders, or a folder of ``XX.txt``."""
    from eliot_lo.errors import EliotError

    own = _results_folder(folder)
    if own is not None:
        return {own[0]: own[1]}
    found: dict[str, _Estimate] = {}
    for sub in sorted(p for p in folder.iterdir() if p.is_dir()):
        res = _results_folder(sub)
        if res is not None:
            if res[0] in found:
                raise EliotError(f"{found[res[0]].path.parent.name} and {sub.name} are both sequence {res[0]}", path=folder)
            found[res[0]] = res[1]
    if found and not any(folder.glob("*.txt")):
        return found
    return {sid: _Estimate(p) for sid, p in _txt_files(folder).items()}


def _txt_files(folder: Path) -> dict[str, Path]:
    """``{sequence id: file}`` of the ``*.txt`` in ``folder``; two files of one id
    (``07.txt`` and ``7.txt``) are an error rather than one silently hiding the other."""
    from eliot_lo.errors import EliotError
    from eliot_lo.io.kitti import sequence_name

    files: dict[str, Path] = {}
    for p in sorted(folder.glob("*.txt")):
        sid = sequence_name(p.stem)
        if sid in files:
            raise EliotError(f"{files[sid].name} and {p.name} are both sequence {sid}", path=folder)
        files[sid] = p
    return files


def _resolve_pairs(gt: Path, est: Path, ids: list[str] | None) -> tuple[dict[str, tuple[Path, _Estimate]], list[str]]:
    """Map sequence ids to (gt file, estimate); also return EST ids skipped for lack of GT."""
    from eliot_lo.errors import EliotError
    from eliot_lo.io.kitti import sequence_name

    for p in (gt, est):
        if not p.exists():
            raise EliotError("not found", path=p)
    if est.is_file() and est.name == "poses_kitti.txt" and _results_folder(est.parent) is not None:
        est = est.parent  # the poses file of a results folder: the folder says where it starts
    if gt.is_dir() and not any(gt.glob("*.txt")) and (gt / "poses").is_dir():
        gt = gt / "poses"  # a KITTI root

    if gt.is_file() and est.is_file():
        if ids is not None and len(ids) != 1:
            raise EliotError("--sequences: give one id when GT and EST are single files")
        sid = ids[0] if ids else sequence_name(gt.stem)
        return {sid: (gt, _Estimate(est))}, []

    est_files = {sequence_name(est.stem): _Estimate(est)} if est.is_file() else _estimate_files(est)
    if est.is_dir() and _results_folder(est) is not None and ids is not None and len(ids) == 1:
        est_files = {ids[0]: next(iter(est_files.values()))}  # one results folder, named by --sequences
    if gt.is_file():  # one ground-truth file: its name (or the one --sequences id) is the id
        if ids is not None and len(ids) != 1:
            raise EliotError("--sequences: give one id when GT is a single file")
        sid = ids[0] if ids else sequence_name(gt.stem)
        if sid not in est_files and est.is_dir() and _results_folder(est) is not None:
            return {sid: (gt, next(iter(est_files.values())))}, []  # the one results folder
        if sid not in est_files:
            raise EliotError(f"no poses file for sequence {sid}", path=est)
        return {sid: (gt, est_files[sid])}, []

    gt_files = _txt_files(gt)
    if est.is_file():  # one estimate file: its name (or the one --sequences id) is the id
        sid = sequence_name(est.stem) if ids is None else (ids[0] if len(ids) == 1 else None)
        if sid is None:
            raise EliotError("--sequences: give one id when EST is a single file")
        if sid not in gt_files:
            raise EliotError(f"no poses file for sequence {sid}", path=gt)
        return {sid: (gt_files[sid], _Estimate(est))}, []
    if ids is not None:
        out = {}
        for sid in ids:
            if sid not in gt_files:
                raise EliotError(f"no ground truth for sequence {sid}", path=gt)
            if sid not in est_files:
                raise EliotError(f"no estimate for sequence {sid}", path=est)
            out[sid] = (gt_files[sid], est_files[sid])
        return out, []
    common = [s for s in est_files if s in gt_files]
    if not common:
        raise EliotError(f"no sequence has both ground truth ({gt}) and an estimate", path=est)
    skipped = [s for s in est_files if s not in gt_files]
    return {s: (gt_files[s], est_files[s]) for s in common}, skipped


def _fmt(x: float | None, digits: int = 3) -> str:
    import math

    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _print_table(report, skipped: list[str], notes: list[str]) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title="KITTI odometry evaluation (devkit metric)")
    columns = ("seq", "poses", "segments", "t_rel\n[%]", "r_rel\n[deg/100m]", "ATE\n[m]", "RPE t\n[m]", "RPE r\n[deg]")
    for col in columns:
        table.add_column(escape(col), justify="right")
    for sid, r in report.sequences.items():
        table.add_row(
            sid,
            str(r.num_poses),
            str(r.segments),
            _fmt(r.t_rel),
            _fmt(r.r_rel),
            _fmt(r.ate_rmse),
            _fmt(r.rpe.trans_rmse, 4),
            _fmt(r.rpe.rot_rmse, 4),
        )
    p = report.pooled
    table.add_section()
    table.add_row("all", "", str(p.num_segments), _fmt(p.t_rel), _fmt(p.r_rel), "", "", "", style="bold")
    console = Console(soft_wrap=True)
    console.print(table)
    if report.align:
        console.print(f"ATE after {report.align} Umeyama alignment.")
    else:
        console.print("ATE without alignment (--align se3|sim3 aligns first; eliot odometry reports it after se3).")
    for note in notes:
        console.print(f"Note: {note}.", highlight=False)
    if skipped:
        console.print(f"No ground truth, skipped: {', '.join(skipped)}")
