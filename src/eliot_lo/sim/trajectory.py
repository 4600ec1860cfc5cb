"""Trajectories to simulate along: KITTI ground truth, any poses file, or a random drive.

:func:`load_trajectory` returns LiDAR-frame poses ``T_world_lidar`` ``(N, 4, 4)`` and
timestamps ``(N,)``:

* ``"00"`` .. ``"10"``: the real KITTI odometry ground truth (camera frame) converted to the
  LiDAR frame with the ``Tr`` of ``calib/00-02.txt`` (``T_world_lidar = inv(Tr) P Tr``), with
  KITTI's own ``times/XX.txt``, shipped with the package (:func:`kitti_gt_root`; another
  folder of the same layout with ``$ELIOT_KITTI_GT``).
* a path to a poses file (12 numbers a line, KITTI camera frame as written by the devkit
  and by ``eliot simulate``). It is converted with the ``calib.txt`` of the KITTI layout it
  sits in (``ROOT/poses/XX.txt`` -> ``ROOT/sequences/XX/calib.txt``) when present, else with
  the 00-02 calibration; timestamps come from that layout's ``times.txt`` when it has one
  line a pose, else a 10 Hz clock.
* ``"random"``: :func:`random_drive`, a seeded kinematic drive with cruising, turns and stops.

``frames`` selects a frame range (``range(a, b)``, ``slice(a, b)``, ``(a, b)`` or ``"a:b"``);
timestamps keep their original values (a stretch of 07 starting at frame 300 starts at
KITTI's time of frame 300).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from eliot_lo.core.geometry import make_se3, rot_y, rot_z
from eliot_lo.errors import EliotError
from eliot_lo.io.frames import parse_frames

__all__ = [
    "KITTI_GT_SEQUENCES",
    "KITTI_GT_PACKAGE_DATA",
    "kitti_calib_00_02",
    "kitti_gt_root",
    "load_trajectory",
    "random_drive",
    "simulated_sequence_id",
]

KITTI_GT_SEQUENCES = tuple(f"{i:02d}" for i in range(11))
#: frames of a random drive when no frame range is given
RANDOM_DEFAULT_FRAMES = 1000

#: KITTI odometry ground truth of 00-10 shipped with the package (``poses/XX.txt``,
#: ``times/XX.txt``, ``calib/00-02.txt``; (c) Geiger, Lenz, Urtasun, CC BY-NC-SA 3.0, see
#: its ``README.md``)
KITTI_GT_PACKAGE_DATA = Path(__file__).resolve().parents[1] / "data" / "kitti_odometry"


def kitti_gt_root() -> Path:
    """The folder with KITTI's ``poses/``, ``times/``, ``calib/``: ``$ELIOT_KITTI_GT`` when
    set, else the package's own copy (:data:`KITTI_GT_PACKAGE_DATA`)."""
    env = os.environ.get("ELIOT_KITTI_GT")
    return Path(env) if env else KITTI_GT_PACKAGE_DATA


def kitti_calib_00_02():
    """The :class:`~eliot_lo.io.kitti.KittiCalib` of sequences 00-02: ``calib/00-02.txt`` of
    :func:`kitti_gt_root`, or the package's when that folder has none."""
    from eliot_lo.io.kitti import read_calib

    path = kitti_gt_root() / "calib" / "00-02.txt"
    return read_calib(path if path.is_file() else KITTI_GT_PACKAGE_DATA / "calib" / "00-02.txt")


def _kitti_id(spec) -> str | None:
    """The KITTI sequence id that ``spec`` names (digits: ``7``, ``"07"``, ``"007"`` -> ``"07"``,
    by :func:`eliot_lo.io.kitti.sequence_name`), else ``None`` (a file, ``random``)."""
    from eliot_lo.io.kitti import sequence_name

    text = str(spec).strip()
    return sequence_name(text) if text.isdigit() else None


def simulated_sequence_id(spec) -> str:
    """The id of a sequence simulated along trajectory ``spec``: the KITTI id it follows
    (``"7"`` -> ``"07"``), else ``"00"`` (a random drive, a poses file)."""
    return _kitti_id(spec) or "00"


def load_trajectory(spec, frames=None, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(T_world_lidar (N, 4, 4), times (N,))`` for a KITTI id, a poses file or ``"random"``.

    See the module docstring. Unknown ids, unreadable files, malformed poses files and
    out-of-bounds frame ranges raise :class:`EliotError`.
    """
    from eliot_lo.io.kitti import KITTI_FRAME_PERIOD, camera_to_lidar, read_calib, read_poses, read_times

    text = str(spec).strip()
    if text.lower() == "random":
        sel = parse_frames(range(RANDOM_DEFAULT_FRAMES) if frames is None else frames, None, what="random drive")
        T, t = random_drive(sel.stop, seed=seed)
        return T[sel.start : sel.stop : sel.step], t[sel.start : sel.stop : sel.step]

    seq = _kitti_id(text)
    if seq is not None:
        if seq not in KITTI_GT_SEQUENCES:
            raise EliotError(
                f"unknown trajectory {spec!r}: KITTI ground truth exists for 00-10 only"
            )
        root = kitti_gt_root()
        if not (root / "poses" / f"{seq}.txt").is_file():
            raise EliotError(f"KITTI ground truth for {seq} not found ($ELIOT_KITTI_GT)", path=root)
        P = read_poses(root / "poses" / f"{seq}.txt")
        times_path = root / "times" / f"{seq}.txt"
        t = read_times(times_path) if times_path.is_file() else np.arange(len(P)) * KITTI_FRAME_PERIOD
        if len(t) != len(P):
            raise EliotError(f"{len(t)} timestamps for {len(P)} poses", path=times_path)
        calib = kitti_calib_00_02()
        T = camera_to_lidar(P, calib.Tr)
    else:
        path = Path(text).expanduser()
        if not path.exists():
            raise EliotError(
                f"unknown trajectory {spec!r}: not a KITTI id (00-10), 'random' or an existing poses file"
            )
        if not path.is_file():
            raise EliotError("trajectory must be a poses file", path=path)
        P, lines = read_poses(path, return_lines=True)
        layout_seq = path.parent.parent / "sequences" / path.stem
        calib_path = layout_seq / "calib.txt"
        calib = read_calib(calib_path) if calib_path.is_file() else kitti_calib_00_02()
        times_path = layout_seq / "times.txt"
        t = None
        if times_path.is_file():
            t = read_times(times_path)
            if len(t) != len(P):
                t = None
        if t is None:
            t = np.arange(len(P), dtype=np.float64) * KITTI_FRAME_PERIOD
        T = camera_to_lidar(P, calib.Tr)
        rot = T[:, :3, :3]
        err = np.abs(np.swapaxes(rot, 1, 2) @ rot - np.eye(3)).max(axis=(1, 2))
        if np.any(err > 1e-3):
            bad = int(np.argmax(err > 1e-3))
            raise EliotError(
                "pose is not a rigid transform (rotation not orthonormal)", path=path, line=int(lines[bad])
            )

    sel = parse_frames(frames, len(T), what=f"trajectory {text}")
    return T[sel.start : sel.stop : sel.step].copy(), t[sel.start : sel.stop : sel.step].copy()


def random_drive(
    num_frames: int,
    seed: int = 0,
    *,
    rate_hz: float = 10.0,
    max_speed: float = 25.0,
    max_accel: float = 2.5,
    max_decel: float = 4.0,
    max_lateral_accel: float = 3.0,
    max_grade: float = 0.04,
) -> tuple[np.ndarray, np.ndarray]:
    """A seeded kinematic drive: ``(T_world_lidar (N, 4, 4), times (N,))`` at ``rate_hz``.

    A unicycle model driven by a sequence of manoeuvres, each lasting a few seconds: cruise
    at a target speed drawn in ``[3, max_speed]`` m/s, turn (left or right, 30-100 deg at the
    yaw rate the lateral-acceleration limit allows), or stop (brake to 0 and wait 1-6 s).
    Speed follows its target within ``max_accel`` / ``max_decel``; the road grade is a slow
    random walk within ``max_grade`` and sets the pitch; roll is zero. The first pose is the
    identity, as in KITTI.
    """
    if num_frames < 1:
        raise EliotError("a random drive needs at least one frame")
    rng = np.random.default_rng([int(seed), 0x7A3])
    dt = 1.0 / rate_hz
    n = int(num_frames)
    speed = np.empty(n)
    yaw_rate = np.empty(n)
    v = float(rng.uniform(5.0, 12.0))
    grade = np.empty(n)
    g = 0.0
    k = 0
    while k < n:
        kind = rng.choice(["cruise", "turn", "stop"], p=[0.6, 0.3, 0.1])
        if kind == "cruise":
            target, duration, omega_of_v = rng.uniform(3.0, max_speed), rng.uniform(3.0, 12.0), None
        elif kind == "turn":
            target = rng.uniform(4.0, 10.0)
            angle = np.deg2rad(rng.uniform(30.0, 100.0)) * rng.choice([-1.0, 1.0])
            omega_of_v = angle
            duration = None
        else:
            target, duration, omega_of_v = 0.0, rng.uniform(1.0, 6.0), None
        steps = 0
        turned = 0.0
        while k < n:
            dv = np.clip(target - v, -max_decel * dt, max_accel * dt)
            v = max(v + dv, 0.0)
            omega = 0.0
            if kind == "turn":
                omega_max = min(0.35, max_lateral_accel / max(v, 1e-3))
                omega = np.sign(omega_of_v) * omega_max if v > 0.5 else 0.0
                if abs(turned + omega * dt) >= abs(omega_of_v):
                    omega = (omega_of_v - turned) / dt
                turned += omega * dt
            g = float(np.clip(g + rng.normal(0.0, 0.002), -max_grade, max_grade))
            speed[k], yaw_rate[k], grade[k] = v, omega, g
            k += 1
            steps += 1
            if kind == "turn" and abs(turned) >= abs(omega_of_v) - 1e-9:
                break
            if kind == "stop" and v == 0.0:
                duration -= dt
                if duration <= 0:
                    break
            if kind == "cruise" and steps * dt >= duration:
                break
    grade[0] = 0.0
    yaw = np.concatenate([[0.0], np.cumsum(yaw_rate[:-1] * dt)])
    pitch = np.arctan(grade)
    step = speed * dt
    # move along the heading of the current frame to reach the next one
    dx = np.cos(yaw) * np.cos(pitch) * step
    dy = np.sin(yaw) * np.cos(pitch) * step
    dz = np.sin(pitch) * step
    pos = np.zeros((n, 3))
    pos[1:] = np.cumsum(np.stack([dx, dy, dz], axis=1)[:-1], axis=0)
    # climbing tilts the forward axis up: rot_y(-pitch) maps x to (cos, 0, sin)
    R = rot_z(yaw) @ rot_y(-pitch)
    T = make_se3(R, pos)
    T[0] = np.eye(4)
    return T, np.arange(n, dtype=np.float64) * dt
