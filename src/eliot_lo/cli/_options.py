"""Options shared by the ``eliot`` commands that run odometry: ``--threads``, ``--frames``,
``--rerun`` and ``--visualize``.

Threads. Every method gets ``--threads`` CPU threads (the rule and the default of
:mod:`eliot_lo.threads`): torch's intra-op threads for ELiOT, ``num_threads`` of small_gicp
(ICP, GICP, the hybrid's refinement) and ``max_num_threads`` of KISS-ICP. A thread count
in a method's ``--config`` file wins over the default, ``--threads`` given on the command
line over both. torch's setting is restored when the command returns.

Frames. ``--frames A:B`` means the same everywhere (``eliot simulate``, ``demo``,
``odometry``): frames A to B-1 of the sequence, either side may be left out (``100:``,
``:50``); it is parsed by :func:`eliot_lo.io.frames.parse_frames`. ``--max-frames N``
is the count ``0:N``.

Recording. ``--rerun FILE.rrd`` writes a rerun recording of the runs (``odometry``,
``benchmark``, ``demo``; :mod:`eliot_lo.odometry.recording`), ``--visualize`` streams them
to a viewer it spawns where a display exists; both are checked before any work
(:func:`eliot_lo.odometry.recording.check_recording`).
"""

from __future__ import annotations

from eliot_lo.errors import EliotError

__all__ = ["check_frames", "frame_range"]

THREADS_HELP = "CPU threads per method (torch, small_gicp, KISS-ICP); 0: all cores. Default 1: never oversubscribes."
DESKEW_HELP = (
    "Deskew every scan (the method's deskew setting): per-point times of PointCloud2 / PCD time "
    "fields, else from the azimuth (KITTI-like sweep). Default: the method's setting (off)."
)
FRAMES_HELP = "Frame range A:B (B exclusive; either side may be left out), as in eliot simulate."
RERUN_HELP = "Write a rerun recording (.rrd) of the run: scans, trajectories, errors (extra 'rerun')."
VISUALIZE_HELP = "Show the run live in a rerun viewer it spawns (needs a display; extra 'rerun')."


def check_frames(text: str | None) -> str | None:
    """``--frames A:B`` checked for its form (integers, forward, not empty) before any work;
    its bounds are checked where the sequence's length is known. ``None`` passes."""
    if text is not None:
        frame_range(text, 2**62)  # no sequence is that long: only the form is checked
    return text


def frame_range(text: str | None, num_frames: int | None) -> range | None:
    """``--frames A:B`` -> ``range`` within ``[0, num_frames)`` (``None`` passes)."""
    if text is None:
        return None
    from eliot_lo.io.frames import parse_frames

    try:
        return parse_frames(text, num_frames, what="data")
    except EliotError as exc:
        raise EliotError(f"--frames: {exc.reason}") from None
