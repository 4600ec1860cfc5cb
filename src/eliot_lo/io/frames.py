"""Frame ranges: the one parser of every command's ``--frames A:B``.

``A:B`` is frames A to B-1 of a sequence; either side may be left out (``100:``, ``:50``).
:func:`parse_frames` also takes a ``range``, a ``slice`` or ``(start, stop)``, and checks the
selection against the sequence's length.
"""

from __future__ import annotations

from eliot_lo.errors import EliotError

__all__ = ["parse_frames"]


def parse_frames(frames, n: int | None, *, what: str = "sequence") -> range:
    """Normalise a frame selection to a ``range`` within ``[0, n)``.

    Accepts ``None`` (all), ``range`` (step allowed), ``slice``, ``(a, b)`` and ``"a:b"``
    (either side may be empty). Raises :class:`EliotError` when it is out of bounds or empty.
    ``n=None`` (an unbounded sequence, such as a random drive) requires an explicit end.
    ``what`` names the sequence in messages.
    """
    if frames is None:
        if n is None:
            raise EliotError(f"the {what} needs a frame range with an end (A:B)")
        return range(n)
    if isinstance(frames, str):
        text = frames.strip()
        parts = text.split(":")
        if len(parts) != 2:
            raise EliotError(f"frame range {frames!r} must look like A:B")
        try:
            a = int(parts[0]) if parts[0].strip() else None
            b = int(parts[1]) if parts[1].strip() else None
        except ValueError:
            raise EliotError(f"frame range {frames!r} must look like A:B with integers") from None
        frames = slice(a, b)
    if isinstance(frames, tuple):
        if len(frames) != 2:
            raise EliotError(f"frame range {frames!r} must be (start, stop)")
        frames = slice(*frames)
    if isinstance(frames, slice):
        start = 0 if frames.start is None else int(frames.start)
        if frames.stop is None:
            if n is None:
                raise EliotError(f"the {what} needs the end of the frame range (A:B)")
            stop = n
        else:
            stop = int(frames.stop)
        frames = range(start, stop, 1 if frames.step is None else int(frames.step))
    if not isinstance(frames, range):
        raise EliotError(f"frames must be a range, slice, (start, stop) or 'A:B', got {frames!r}")
    if frames.step <= 0:
        raise EliotError(f"frame range {frames!r} must go forward")
    if len(frames) == 0:
        raise EliotError(f"frame range {frames.start}:{frames.stop} is empty")
    if frames.start < 0 or (n is not None and frames[-1] >= n):
        bound = "" if n is None else f" (the {what} has {n} frames, 0:{n})"
        raise EliotError(f"frame range {frames.start}:{frames.stop} is out of bounds{bound}")
    return frames
