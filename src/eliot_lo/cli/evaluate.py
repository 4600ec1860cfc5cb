"""``eliot evaluate GT EST [EST ...]``: the KITTI devkit metric (t_rel, r_rel), ATE and RPE
of one or more estimates against one ground truth, in one table and one set of figures.

GT is a KITTI poses file or a folder of ``XX.txt`` (a KITTI root with a ``poses/`` folder is
accepted). Each EST is a trajectory file: KITTI poses text, TUM text or ``.npy``
(:mod:`eliot_lo.io.poses` tells them apart by content); a folder of such ``XX.txt`` /
``XX.npy`` files; a results folder of ``eliot odometry`` (``poses_kitti.txt`` +
``config.yaml``: the sequence id, the first frame and the frame of the poses come from the
config; any of its poses files stands for the folder); or a folder of results folders
(``eliot benchmark --out OUT``: ``OUT/METHOD`` holds one per sequence). With folders, every
sequence that has both is evaluated (the devkit skips results without ground truth);
``--sequences`` picks ids and makes a missing one an error. Each EST is named in the table,
the JSON and the figures by its method (results folders) or its file or folder name; two
of the same name are named by their paths. A file whose name is not a sequence of a GT
with one sequence is that sequence's.

Frames. The ground truth is taken as it is (KITTI's poses are in the left camera frame).
An estimate's frame comes from its results folder, else from ``--frame``: a KITTI text
file without it is in the camera frame (KITTI's convention); a TUM or ``.npy`` file has
no such convention, so without ``--frame`` it is an error. A LiDAR-frame estimate is
scored in the camera frame, ``P = Tr T_world_lidar inv(Tr)``, when a calibration is known
(``--calib FILE``, else the ``sequences/XX/calib.txt`` of the KITTI root that GT is or is
in); without one it is scored against the ground truth as it is (which must then be in
the LiDAR frame too), and the output says so. TUM timestamps are not used: poses are
matched to the ground truth in order, as KITTI files are.

An estimate shorter than its ground truth (a ``--max-frames`` or ``--frames A:B`` run) is
scored on the frames it covers, and the output says so: a results folder says where it
starts (against a ground truth of exactly its length, its own ``gt_kitti.txt``, from that
file's start); for a plain poses file the user says it with ``--frames A:B`` (B - A poses), else
it is an error, as is a longer one. An estimate from a later frame that starts at the
identity (every run of ``eliot odometry``, KITTI's convention for a trajectory) is scored,
for the ATE without alignment, against the ground truth of its frames moved to start there
too, ``inv(G_A) G_k`` (what the run's own ``gt_kitti.txt`` holds), so that the two are
compared in one frame; t_rel and r_rel do not depend on it, and an alignment removes it. ``--json`` and ``--plots`` are written like every
command's outputs: all of them at the end, or none. ``--plots`` holds the overlay of all
estimates (:func:`eliot_lo.plots.plot_comparison`). The ATE is without alignment unless
``--align se3|sim3`` (``eliot odometry`` reports it after SE(3) alignment); the table says
which. The JSON of one EST is its report (``sequences``, ``pooled``, ``inputs``,
``notes``); of several, ``estimates: {name: report}``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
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


#: the poses files of a results folder; each stands for the folder
_RESULTS_POSES = ("poses_kitti.txt", "poses_tum.txt", "poses.npy")


def evaluate(
    gt: Annotated[Path, typer.Argument(help="Ground truth: KITTI poses file, folder of XX.txt or KITTI root.")],
    est: Annotated[
        list[Path],
        typer.Argument(help="Estimates: KITTI / TUM / .npy poses files, folders of them, results folders of eliot odometry or benchmark."),
    ],
    sequences: Annotated[
        str | None, typer.Option("--sequences", "-s", help="Comma-separated sequence ids, e.g. 07,08.")
    ] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the results as JSON here.")] = None,
    plots: Annotated[Path | None, typer.Option("--plots", help="Write the overlay PNG plots into this folder.")] = None,
    align: Annotated[Align, typer.Option("--align", help="Alignment before the ATE.")] = Align.none,
    frame: Annotated[
        Frame | None,
        typer.Option("--frame", help="Frame of the poses in estimate files: KITTI text (default camera), TUM and .npy (required); results folders say their own."),
    ] = None,
    calib: Annotated[
        Path | None,
        typer.Option("--calib", help="KITTI calib.txt whose Tr puts LiDAR-frame estimates in the camera frame (default: the GT root's sequences/XX/calib.txt)."),
    ] = None,
    segments: Annotated[bool, typer.Option("--segments", help="Include per-segment errors in the JSON.")] = False,
    frames: Annotated[
        str | None, typer.Option("--frames", "-f", help="Ground-truth frames A:B of shorter EST files (B exclusive).")
    ] = None,
) -> int:
    """Evaluate one or more estimates against ground truth exactly like the KITTI devkit (t_rel %, r_rel deg/100 m)."""
    import json

    from eliot_lo.core.metrics import kitti_evaluate
    from eliot_lo.io.paths import check_output_dir, check_output_file
    from eliot_lo.io.atomic import Staging, atomic_write_text
    from eliot_lo.io.kitti import read_calib
    from eliot_lo.plots import comparison_files

    inputs_given = [gt, *est, calib]
    check_output_file(json_path, "--json", inputs=inputs_given)
    check_output_dir(plots, "--plots", inputs=inputs_given)
    ids = _parse_ids(sequences)
    if calib is not None:
        read_calib(calib)  # a bad file is refused before any work
    runs = _resolve_runs(gt, est, ids)
    all_ids = list(dict.fromkeys(sid for run in runs for sid in run.pairs))
    if plots is not None:  # every figure's path, before any work
        for name in comparison_files(all_ids):
            check_output_file(plots / name, "--plots")
    gt_cache: dict[Path, tuple] = {}
    scored = [_score(run, gt, gt_cache, frames, frame, calib, rebase=align is Align.none) for run in runs]
    reports = {s.name: kitti_evaluate(s.pairs, align=None if align is Align.none else align.value) for s in scored}

    _print_table(scored, reports, report_align=align)
    with Staging() as staged:  # the JSON and the figures appear together, or none of them
        if json_path is not None:
            each = {}
            for s in scored:
                data = reports[s.name].to_dict(segments=segments)
                data["inputs"], data["notes"] = s.inputs, s.notes
                each[s.name] = data
            if len(scored) == 1:
                (out,) = each.values()
            else:
                out = {"estimates": each, "notes": [f"{s.name}: {n}" for s in scored for n in s.notes]}
            atomic_write_text(staged.file(json_path), json.dumps(out, indent=2, allow_nan=False) + "\n")
        if plots is not None:
            _plot(staged.folder(plots), scored, reports, gt_cache)
        staged.commit()
    return 0


@dataclass(frozen=True)
class _Estimate:
    """An estimate's poses file, the dataset frame of its first pose, its frame (if known)
    and its method (a results folder's)."""

    path: Path
    first_frame: int = 0
    frame: str | None = None
    from_results: bool = False  # a results folder's: first_frame and frame are known
    method: str | None = None


@dataclass(frozen=True)
class _Run:
    """One EST argument: its name and ``{sequence id: (gt file, estimate)}``."""

    name: str
    path: Path
    pairs: dict[str, tuple[Path, _Estimate]]
    skipped: list[str]  # its sequences without ground truth


@dataclass
class _Scored:
    """One EST read and put in the ground truth's frame, ready for the metric."""

    name: str
    skipped: list[str]
    pairs: dict = field(default_factory=dict)  # sid -> (gt of the scored frames, estimate)
    first: dict = field(default_factory=dict)  # sid -> ground-truth frame of the first pose
    given_frame: dict = field(default_factory=dict)  # sid -> lidar-as-given, camera or None
    gt_files: dict = field(default_factory=dict)  # sid -> gt file
    inputs: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def _resolve_runs(gt: Path, est: list[Path], ids: list[str] | None) -> list[_Run]:
    """The EST arguments as runs, each named (see the module docs); :class:`EliotError` for
    one given twice."""
    from eliot_lo.errors import EliotError

    runs, seen = [], {}
    for e in est:
        pairs, skipped = _resolve_pairs(gt, e, ids)
        key = frozenset(est_file.path.resolve() for _, est_file in pairs.values())  # the files it reads
        if key in seen:
            raise EliotError(f"is the estimate {seen[key]} given twice", path=e)
        seen[key] = e
        runs.append(_Run(_run_name(e, pairs), e, pairs, skipped))
    names = [r.name for r in runs]
    return [r if names.count(r.name) == 1 else _Run(str(r.path), r.path, r.pairs, r.skipped) for r in runs]


def _run_name(path: Path, pairs: dict[str, tuple[Path, _Estimate]]) -> str:
    """A results folder's (or folder of them) method, else the file's stem or folder's name."""
    methods = {e.method for _, e in pairs.values()}
    if len(methods) == 1 and None not in methods:
        return methods.pop()
    if path.is_file() and path.name in _RESULTS_POSES:
        return path.parent.name
    return path.stem if path.is_file() else path.absolute().name


def _score(run: _Run, gt: Path, gt_cache: dict, frames: str | None, frame: Frame | None, calib: Path | None,
           *, rebase: bool = True) -> _Scored:
    """Read ``run``'s estimates and ground truth, check them, pick the scored frames and
    put each estimate in the frame it is scored in (see the module docs); ``rebase``: the
    ground truth of an estimate from a later frame that starts at the identity is moved to
    start there too (for the ATE without alignment; an alignment makes it moot)."""
    import numpy as np

    from eliot_lo.core.geometry import inverse
    from eliot_lo.errors import EliotError
    from eliot_lo.io.kitti import lidar_to_camera, read_poses
    from eliot_lo.io.poses import read_pose_file

    out = _Scored(run.name, run.skipped)
    for sid, (gt_file, est_file) in run.pairs.items():
        if gt_file not in gt_cache:
            gt_cache[gt_file] = read_poses(gt_file, return_lines=True)
            _check_poses(*gt_cache[gt_file], gt_file)
        G = gt_cache[gt_file][0]
        read = read_pose_file(est_file.path)
        _check_poses(read.poses, read.lines, est_file.path)
        P = read.poses
        first, n = _first_frame(est_file, len(P), len(G), frames)
        if first + n > len(G):
            raise EliotError(
                f"{n} poses from frame {first}, but ground truth {gt_file} has {len(G)}: the estimate is longer",
                path=est_file.path,
            )
        if (first, n) != (0, len(G)):
            where = "the common prefix" if first == 0 else "where the run started"
            out.notes.append(
                f"sequence {sid}: the estimate has {n} of the {len(G)} ground-truth poses: "
                f"scored frames {first}-{first + n - 1} ({where})"
            )
        est_frame = _estimate_frame(est_file, read.format, frame)
        entry = {"gt": str(gt_file), "est": str(est_file.path), "format": read.format, "frame": est_frame,
                 "frames": [first, first + n], "gt_poses": len(G)}
        out.given_frame[sid] = est_frame
        if est_frame == "lidar":
            found = _calibration(gt, calib, sid)
            if found is not None:
                P = lidar_to_camera(P, found[0])
                entry["calib"] = str(found[1])
                out.given_frame[sid] = "camera"
                out.notes.append(f"sequence {sid}: the estimate is in the LiDAR frame; scored in the camera frame "
                                 f"with the Tr of {found[1]}")
            else:
                why = "no calibration was known to the run" if est_file.from_results else "no calibration is given"
                out.notes.append(f"sequence {sid}: the estimate is in the LiDAR frame ({why}): scored against the "
                                 "ground truth as it is (--calib, or GT in a KITTI root, scores it in the camera frame)")
        G_scored = G[first : first + n]
        if rebase and first > 0 and np.allclose(P[0], np.eye(4), atol=1e-6):  # it starts where its run started
            G_scored = inverse(G_scored[0]) @ G_scored
        out.pairs[sid] = (G_scored, P)
        out.first[sid] = first
        out.gt_files[sid] = gt_file
        out.inputs[sid] = entry
    return out


def _check_poses(poses, lines, path: Path) -> None:
    """:class:`EliotError` at the file line (or index, for ``.npy``) of a non-finite or singular pose."""
    from eliot_lo.core.metrics import find_invalid_pose
    from eliot_lo.errors import EliotError

    bad = find_invalid_pose(poses)
    if bad is not None:
        if lines is None:
            raise EliotError(f"pose {bad[0]} {bad[1]}", path=path)
        raise EliotError(f"pose {bad[1]}", path=path, line=int(lines[bad[0]]))


def _estimate_frame(est: _Estimate, fmt: str, frame: Frame | None) -> str | None:
    """The frame of an estimate's poses: its results folder's, else ``--frame``, else
    ``camera`` for KITTI text; :class:`EliotError` for a TUM or ``.npy`` file without it."""
    from eliot_lo.errors import EliotError

    if est.from_results:
        return est.frame
    if frame is not None:
        return frame.value
    if fmt == "kitti":
        return "camera"
    what = "a TUM trajectory" if fmt == "tum" else "a .npy poses file"
    raise EliotError(
        f"{what} does not say the frame of its poses: give --frame lidar (T_world_lidar, as eliot odometry "
        "writes poses_tum.txt and poses.npy) or --frame camera (KITTI's left camera, like the ground truth)",
        path=est.path,
    )


def _kitti_root(gt: Path) -> Path | None:
    """The KITTI root that ``gt`` is or is in (``ROOT``, ``ROOT/poses``, ``ROOT/poses/XX.txt``), else ``None``."""
    for root in (gt, gt.parent, gt.parent.parent):
        if (root / "sequences").is_dir() and (root == gt or gt.is_relative_to(root / "poses")):
            return root
    return None


def _calibration(gt: Path, calib: Path | None, sid: str):
    """``(Tr, file)`` of sequence ``sid``: ``--calib``, else the GT root's ``sequences/SID/calib.txt``; else ``None``."""
    from eliot_lo.io.kitti import read_calib

    if calib is not None:
        return read_calib(calib).Tr, calib
    root = _kitti_root(gt)
    if root is None or not (root / "sequences" / sid / "calib.txt").is_file():
        return None
    path = root / "sequences" / sid / "calib.txt"
    return read_calib(path).Tr, path


def _plot(folder: Path, scored: list[_Scored], reports: dict, gt_cache: dict) -> None:
    """The overlay figures of every estimate (:func:`eliot_lo.plots.plot_comparison`)."""
    from eliot_lo.plots import SequenceTracks, Track, plot_comparison

    sequences: dict[str, SequenceTracks] = {}
    for sid in dict.fromkeys(sid for s in scored for sid in s.pairs):
        here = [s for s in scored if sid in s.pairs]
        gt_file = here[0].gt_files[sid]
        tracks = {s.name: Track(s.pairs[sid][1], reports[s.name].sequences[sid].errors, s.first[sid]) for s in here}
        lidar = all(s.given_frame[sid] == "lidar" for s in here)  # scored as given, in the LiDAR frame
        sequences[sid] = SequenceTracks(gt_cache[gt_file][0], tracks, plane="xy" if lidar else "xz")
    plot_comparison(folder, sequences, {s.name: reports[s.name].pooled for s in scored})


def _first_frame(est: _Estimate, n: int, n_gt: int, frames: str | None) -> tuple[int, int]:
    """``(first ground-truth frame, poses)`` of an estimate of ``n`` poses (see the module docs)."""
    from eliot_lo.cli._options import frame_range
    from eliot_lo.errors import EliotError

    if est.from_results and n == n_gt:  # the run's own ground truth (its gt_kitti.txt): from its start
        return 0, n
    if frames is None or est.from_results:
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


def _results_folder(folder: Path) -> tuple[str, _Estimate] | None:
    """``(sequence id, estimate)`` of an ``eliot odometry`` results folder
    (:func:`eliot_lo.odometry.results.read_results`), else ``None``."""
    from eliot_lo.io.kitti import sequence_name
    from eliot_lo.odometry.results import read_results

    found = read_results(folder)
    if found is None:
        return None
    method = found.run.method if found.run is not None else None
    estimate = _Estimate(found.poses_kitti, found.first_frame, found.kitti_frame, from_results=True, method=method)
    return sequence_name(found.sequence), estimate


def _estimate_files(folder: Path) -> dict[str, _Estimate]:
    """``{sequence id: estimate}`` of an EST folder: a results folder, a folder of results
    folders, or a folder of ``XX.txt`` / ``XX.npy``."""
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
    files = _pose_files(folder, ("*.txt", "*.npy"))
    if found and not files:
        return found
    return {sid: _Estimate(p) for sid, p in files.items()}


def _pose_files(folder: Path, patterns: tuple[str, ...] = ("*.txt",)) -> dict[str, Path]:
    """``{sequence id: file}`` of the files ``patterns`` in ``folder``; two files of one id
    (``07.txt`` and ``7.txt``, or ``07.npy``) are an error rather than one silently hiding the other."""
    from eliot_lo.errors import EliotError
    from eliot_lo.io.kitti import sequence_name

    files: dict[str, Path] = {}
    for p in sorted(p for pattern in patterns for p in folder.glob(pattern)):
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
    if est.is_file() and est.name in _RESULTS_POSES and _results_folder(est.parent) is not None:
        est = est.parent  # a poses file of a results folder: the folder says where it starts, and its frame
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

    gt_files = _pose_files(gt)
    if est.is_file():  # one estimate file: its name (or the one --sequences id, or GT's only one) is the id
        sid = sequence_name(est.stem) if ids is None else (ids[0] if len(ids) == 1 else None)
        if ids is None and sid not in gt_files and len(gt_files) == 1:
            (sid,) = gt_files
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


def _print_table(scored: list[_Scored], reports: dict, *, report_align: Align) -> None:
    """One table of every estimate: per sequence a row each, then each one's pooled row."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title="KITTI odometry evaluation (devkit metric)")
    columns = ("estimate", "seq", "poses", "segments", "t_rel\n[%]", "r_rel\n[deg/100m]", "ATE\n[m]", "RPE t\n[m]",
               "RPE r\n[deg]")
    for k, col in enumerate(columns):
        table.add_column(escape(col), justify="left" if k == 0 else "right")
    for sid in dict.fromkeys(sid for s in scored for sid in s.pairs):
        for s in scored:
            r = reports[s.name].sequences.get(sid)
            if r is None:
                continue
            table.add_row(
                escape(s.name), sid, str(r.num_poses), str(r.segments), _fmt(r.t_rel), _fmt(r.r_rel),
                _fmt(r.ate_rmse), _fmt(r.rpe.trans_rmse, 4), _fmt(r.rpe.rot_rmse, 4),
            )
    table.add_section()
    for s in scored:
        p = reports[s.name].pooled
        table.add_row(escape(s.name), "all", "", str(p.num_segments), _fmt(p.t_rel), _fmt(p.r_rel), "", "", "",
                      style="bold")
    console = Console(soft_wrap=True)
    if not console.is_terminal:  # a file or a pipe: do not squeeze the table into 80 columns
        console = Console(soft_wrap=True, width=200)
    console.print(table)
    if report_align is not Align.none:
        console.print(f"ATE after {report_align.value} Umeyama alignment.")
    else:
        console.print("ATE without alignment (--align se3|sim3 aligns first; eliot odometry reports it after se3).")
    several = len(scored) > 1
    for s in scored:
        for note in s.notes:
            console.print(f"Note: {s.name + ': ' if several else ''}{note}.", highlight=False, markup=False)
        if s.skipped:
            console.print(f"{s.name + ': ' if several else ''}No ground truth, skipped: {', '.join(s.skipped)}",
                          highlight=False, markup=False)
