"""Options shared by the ``eliot`` commands that run odometry: ``--threads`` and ``--frames``.

Threads. Every method gets ``--threads`` CPU threads (the rule and the default of
:mod:`eliot_lo.threads`): torch's intra-op threads for ELiOT, ``num_threads`` of small_gicp
(ICP, GICP, the hybrid's refinement) and ``max_num_threads`` of KISS-ICP. A thread count
in a method's ``--config`` file wins over the default, ``--threads`` given on the command
line over both. torch's setting is restored when the command returns.

Frames. ``--frames A:B`` means the same everywhere (``eliot simulate``, ``demo``,
``odometry``): frames A to B-1 of the sequence, either side may be left out (``100:``,
``:50``); it is parsed by :func:`eliot_lo.sim.trajectory.parse_frames`. ``--max-frames N``
is the count ``0:N``.
"""

from __future__ import annotations

from typing import Any

from eliot_lo.errors import EliotError

__all__ = ["frame_range", "method_thread_options"]

THREADS_HELP = "CPU threads per method (torch, small_gicp, KISS-ICP); 0: all cores. Default 1: never oversubscribes."
FRAMES_HELP = "Frame range A:B (B exclusive; either side may be left out), as in eliot simulate."


def method_thread_options(method: str, threads: int, options: dict[str, Any], *, override: bool) -> dict[str, Any]:
    """``options`` of ``method`` with its thread settings; ``override``: replace ones already set."""
    out = dict(options)
    key = "max_num_threads" if method == "kiss_icp" else "num_threads"
    if override or key not in out:
        out[key] = threads
    if method == "eliot_gicp":  # the GICP refinement has its own setting
        gicp = dict(out.get("gicp") or {})
        if override or "num_threads" not in gicp:
            gicp["num_threads"] = threads
        out["gicp"] = gicp
    return out


def frame_range(text: str | None, num_frames: int | None) -> range | None:
    """``--frames A:B`` -> ``range`` within ``[0, num_frames)`` (``None`` passes)."""
    if text is None:
        return None
    from eliot_lo.sim.trajectory import parse_frames

    try:
        return parse_frames(text, num_frames, what="data")
    except EliotError as exc:
        raise EliotError(f"--frames: {exc.reason}") from None
