"""The ``eliot`` command line: a thin typer app over the library.

Each command lives in its own module (``cli/evaluate.py``, ``cli/simulate.py``, ...) and
keeps heavy imports (torch, matplotlib, Lightning) inside its body so ``--help`` is instant.
:func:`main` turns an :class:`~eliot_lo.errors.EliotError` into a one-line message on
stderr and the error's exit code (2), with no traceback; so does an ``OSError`` that a
command did not foresee (``eliot: error: FILE: reason``). Output paths are checked before
any work by :mod:`eliot_lo.io.paths`.

Signals. SIGINT and SIGTERM are handled alike: the running command is interrupted with
:class:`Terminated` (a ``KeyboardInterrupt``), so every ``finally`` / ``except
BaseException`` cleanup runs and removes the command's temporary output folder; then one
line is printed and the exit code is 130 (SIGINT) or 143 (SIGTERM, 128 + 15), as a shell
reports a process killed by that signal. Nothing is committed after a signal, even when
the interrupted code swallowed the exception (see :mod:`eliot_lo.io.atomic`). Training
keeps its last complete checkpoint (they are written atomically). Warnings are printed as one line each, ``eliot: warning: ...``.
"""

from __future__ import annotations

import contextlib
import errno
import importlib
import os
import signal
import sys
import warnings

import typer

from eliot_lo.errors import EliotError

app = typer.Typer(
    name="eliot",
    help="ELiOT learned LiDAR odometry: simulate, train, run, evaluate, compare.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _print_version(value: bool) -> None:
    if value:
        from eliot_lo import __version__

        typer.echo(f"eliot-lo {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """ELiOT learned LiDAR odometry: simulate, train, run, evaluate, compare."""


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when the process receives SIGTERM (handled like Ctrl-C)."""


#: exit code of a command stopped by SIGTERM (128 + 15, what a shell reports)
EXIT_SIGTERM = 128 + signal.SIGTERM
EXIT_SIGINT = 128 + signal.SIGINT


# command name -> module under eliot_lo.cli exposing a function of the same name
# (with ``-`` replaced by ``_``).
_COMMANDS = ["evaluate", "simulate", "train", "export", "odometry", "benchmark", "attention", "demo", "config"]

for _name in _COMMANDS:
    try:
        _mod = importlib.import_module(f"eliot_lo.cli.{_name}")
    except ModuleNotFoundError as _exc:  # a command whose module is not written yet
        if _exc.name != f"eliot_lo.cli.{_name}":
            raise
        continue
    app.command(_name)(getattr(_mod, _name.replace("-", "_")))


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``eliot`` console script."""
    try:  # typer >= 0.22 vendors click
        from typer._click.exceptions import ClickException
    except ImportError:  # pragma: no cover - older typer
        from click.exceptions import ClickException

    from eliot_lo.io.atomic import reset_signals, signals_received

    reset_signals()
    try:
        return _run(argv, signals_received(), ClickException)
    finally:  # the next command (in the same process) starts with none
        reset_signals()


def _run(argv: list[str] | None, received: list[int], ClickException: type) -> int:
    """Run the command; ``received``: the signals noted while it ran."""
    try:
        try:
            with _signals_interrupt(), _one_line_warnings(), _broken_pipe_is_an_error():
                rv = app(args=argv, standalone_mode=False)
        except BaseException:
            if received:  # whatever the interrupted code turned the interrupt into
                return _interrupted(received[0], argv)
            raise
    except EliotError as exc:
        print(f"eliot: error: {exc}", file=sys.stderr)
        return _exit(exc.exit_code, argv)
    except OSError as exc:  # a file the checks up front could not foresee (disk full, race, ...)
        print(f"eliot: error: {_os_error_message(exc)}", file=sys.stderr)
        return _exit(EliotError.exit_code, argv)
    except SystemExit as exc:  # click's answer to a closed standard output: exit 1, no word
        if not isinstance(exc.__context__, BrokenPipeError):
            raise
        with contextlib.suppress(OSError, ValueError):  # nothing more goes there, at exit neither
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        print("eliot: error: <standard output>: closed before the command finished (broken pipe)", file=sys.stderr)
        return _exit(EliotError.exit_code, argv)
    except ClickException as exc:
        exc.show()
        return _exit(exc.exit_code, argv)
    except (KeyboardInterrupt, typer.Abort):
        return _interrupted(signal.SIGINT, argv)
    if received:  # a command that caught the interrupt and returned
        return _interrupted(received[0], argv)
    code = rv if isinstance(rv, int) else 0
    return _exit(code, argv)


def _interrupted(signum: int, argv: list[str] | None) -> int:
    if signum == signal.SIGTERM:
        print("eliot: terminated (SIGTERM)", file=sys.stderr)
        return _exit(EXIT_SIGTERM, argv)
    print("eliot: interrupted", file=sys.stderr)
    return _exit(EXIT_SIGINT, argv)


@contextlib.contextmanager
def _signals_interrupt():
    """SIGTERM raises :class:`Terminated` in the main thread (like SIGINT's
    ``KeyboardInterrupt``); the previous handlers are restored afterwards. The handlers note
    the signals (:func:`eliot_lo.io.atomic.record_signal`), so the exit code is right
    even when the interrupted code reports the interrupt otherwise (Lightning turns it into
    ``sys.exit(1)``) or swallows it, and nothing is committed after one."""
    from eliot_lo.io.atomic import record_signal

    def on_sigterm(signum, frame):
        if record_signal(signal.SIGTERM):  # else: inside a commit, raised when it ends
            raise Terminated()

    def on_sigint(signum, frame):
        if record_signal(signal.SIGINT):
            raise KeyboardInterrupt()

    try:
        previous = {signal.SIGTERM: signal.signal(signal.SIGTERM, on_sigterm)}
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            previous[signal.SIGINT] = signal.signal(signal.SIGINT, on_sigint)
    except ValueError:  # not the main thread: signals stay as they are
        yield
        return
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def _broken_pipe_is_an_error():
    """A closed standard output (``eliot ... | head -c 0``) raises ``BrokenPipeError`` from
    rich too (not its own silent ``SystemExit(1)``), reported in one line, exit 2."""
    from rich.console import Console

    def on_broken_pipe(self):
        raise BrokenPipeError(errno.EPIPE, os.strerror(errno.EPIPE), "<standard output>")

    before = Console.on_broken_pipe
    Console.on_broken_pipe = on_broken_pipe
    try:
        yield
    finally:
        Console.on_broken_pipe = before


@contextlib.contextmanager
def _one_line_warnings():
    """Warnings (an unnamed intensity field, ...) as ``eliot: warning: MESSAGE`` lines."""
    def show(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        print(f"eliot: warning: {text}", file=sys.stderr if file is None else file)

    before = warnings.showwarning
    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = before


def _os_error_message(exc: OSError) -> str:
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is None:
        return reason
    where = f"{exc.filename}"
    if exc.filename2 is not None:
        where += f" -> {exc.filename2}"
    return f"{where}: {reason}"


def _exit(code: int, argv: list[str] | None) -> int:
    # When called programmatically (tests pass argv), return the code; as a script, exit.
    if argv is None:
        sys.exit(code)
    return code
