"""The network of a learned estimator in its own process (:class:`NetworkWorker`).

A thread is not enough to run the network beside a registration whose C++ holds Python's
lock the whole time (``kiss_icp``'s bindings do): the network's Python code between its
torch operations waits for every registration to finish. A process of its own has its own
interpreter, so the two run on two cores at once.

Contract:

* one process per worker, started when the worker is made (the weights load there, once):
  a fresh interpreter (``python -m eliot_lo.odometry.worker``) that imports this package
  from where the caller imported it, and nothing of the caller's script, so a script
  without a ``__main__`` guard is safe; it holds the network's reference scan, like
  :class:`~eliot_lo.odometry.learned.EliotPredictor`;
* :meth:`NetworkWorker.submit` sends prepared scans (``EliotPredictor.prepare``'s arrays) and
  returns at once; :meth:`Pending.result` waits for ``EliotPredictor.motions`` of them (the
  same code on the same inputs). Several calls may be in flight: the process runs them in
  the order they were sent, each against the reference the one before left, so a caller
  that sends the next frames before it waits for the first keeps the network busy while it
  does its own work;
* an error in the process comes back as :class:`EliotError` with its message, at
  :meth:`Pending.result` (or when the worker is made: missing weights); a process that
  died is an :class:`EliotError` there too;
* :meth:`NetworkWorker.reset` clears the reference (a new sequence);
  :meth:`NetworkWorker.close` ends the process, and so does the worker's garbage collection
  or the interpreter's exit.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import weakref
from collections import deque
from collections.abc import Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from eliot_lo.errors import EliotError

__all__ = ["NetworkWorker", "Pending"]


def _serve(conn: Connection) -> None:
    """The process's loop: first ``(cfg, threads)``, answered ``("ok", None)`` once the
    weights loaded; then ``("motions", prepared)`` -> ``("ok", motions)`` or
    ``("error", message)``; ``("reset",)``; ``("close",)`` or a closed pipe ends it."""
    from eliot_lo.odometry.learned import EliotPredictor

    try:
        cfg, threads = conn.recv()
        net = EliotPredictor(cfg.model_copy(update={"num_threads": threads}))
    except Exception as exc:  # noqa: BLE001 - carried back to the parent
        conn.send(("error", str(exc)))
        return
    conn.send(("ok", None))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] == "close":
            return
        if msg[0] == "reset":
            net.reset()
            continue
        try:
            conn.send(("ok", net.motions(msg[1])))
        except Exception as exc:  # noqa: BLE001 - carried back to the parent
            conn.send(("error", f"{type(exc).__name__}: {exc}" if not isinstance(exc, EliotError) else str(exc)))


def _stop(conn: Connection, process: subprocess.Popen) -> None:
    try:
        conn.send(("close",))
    except (OSError, ValueError):
        pass
    try:
        process.wait(timeout=5)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=5)
    conn.close()


class Pending:
    """One :meth:`NetworkWorker.submit` call: :meth:`result` waits for its motions (and
    receives the answers of the calls sent before it on the way); later calls return the
    same list or raise the same error."""

    def __init__(self, worker: NetworkWorker):
        self._worker = worker
        self._done = False
        self._out: list[np.ndarray | None] | None = None
        self._error: EliotError | None = None

    def result(self) -> list[np.ndarray | None]:
        while not self._done:
            self._worker._receive_next()
        if self._error is not None:
            raise self._error
        return self._out


class NetworkWorker:
    """``EliotPredictor.motions`` in a spawned process; see the module docstring. ``cfg``:
    the estimator's :class:`~eliot_lo.odometry.learned.EliotConfig` (or a subclass);
    ``threads``: the process's torch threads."""

    def __init__(self, cfg, threads: int = 1):
        ours, theirs = socket.socketpair()
        package_root = str(Path(__file__).resolve().parents[2])  # where this eliot_lo was imported from
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")])))
        self._process = subprocess.Popen(
            [sys.executable, "-m", "eliot_lo.odometry.worker", str(theirs.fileno())],
            pass_fds=(theirs.fileno(),), env=env, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        theirs.close()
        self._conn = Connection(ours.detach())
        self._in_flight: deque[Pending] = deque()
        self._finalizer = weakref.finalize(self, _stop, self._conn, self._process)
        try:
            self._conn.send((cfg, int(threads)))
        except OSError:
            pass  # the process ended already: _receive says so
        self._receive()  # the weights loaded (or their error)

    def _receive(self) -> Any:
        try:
            status, payload = self._conn.recv()
        except (EOFError, OSError):
            raise EliotError("the network's worker process ended unexpectedly") from None
        if status == "error":
            raise EliotError(payload)
        return payload

    def _receive_next(self) -> None:
        """The answer of the oldest call in flight, into its :class:`Pending`."""
        pending = self._in_flight.popleft()
        try:
            pending._out = self._receive()
        except EliotError as exc:
            pending._error = exc
            if not self.alive:  # no answer will come for the others either
                for other in self._in_flight:
                    other._error, other._done = exc, True
                self._in_flight.clear()
        pending._done = True

    def submit(self, prepared: Sequence[np.ndarray]) -> Pending:
        """Send ``motions`` of ``prepared``, after the calls in flight."""
        try:
            self._conn.send(("motions", list(prepared)))
        except (OSError, ValueError):
            raise EliotError("the network's worker process ended unexpectedly") from None
        pending = Pending(self)
        self._in_flight.append(pending)
        return pending

    def reset(self) -> None:
        """Wait for the calls in flight (their results are dropped), then clear the reference."""
        while self._in_flight:
            self._receive_next()
        self._conn.send(("reset",))

    def close(self) -> None:
        self._finalizer()

    @property
    def alive(self) -> bool:
        return self._process.poll() is None


if __name__ == "__main__":  # the worker process: its end of the socket pair is argv[1]
    _serve(Connection(int(sys.argv[1])))
