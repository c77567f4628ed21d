"""The ``microdisp`` command.

    microdisp simulate data/twin --scenario demo --seed 2021   # a dataset from the digital twin
    microdisp validate data/twin                               # check it without calibrating
    microdisp run data/twin --out reports                      # calibrate ... report
    microdisp report reports/<dataset id>                      # re-render the report only

Exit codes (docs/dataset.md): 0 every sensor succeeded, 2 some sensors (or the monitoring) failed
(the others are written and run.json says why), 1 nothing could be done (an unreadable dataset, an
unusable --out, an unreachable Prefect API) or a usage error. No traceback reaches the user: an
unexpected error is one line (``-v`` logs its traceback).

Layout: one module per command under ``pipelines/cli/`` (``run.py``, ``validate.py`` ...). Each
has ``register(subparsers)``, which adds its sub-parser and sets ``handler``; it is listed in
:data:`COMMANDS`. Command modules import only the standard library at module level; polars,
dataframely, prefect, matplotlib and the pipeline modules are imported inside the handlers, so
``microdisp --help`` and argument errors stay fast (benchmarks/bench_cli.py).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import signal
import sqlite3
import sys
import threading
from collections.abc import Iterator, Sequence
from types import FrameType
from typing import NoReturn

from pipelines.cli.common import (
    EXIT_CODES_TEXT,
    PREFECT_DEFAULTS,
    UsageParser,
    fail,
    print_outcome,
    progress_display,
    renderer,
    setup_logging,
)

__all__ = [
    "COMMANDS",
    "EXIT_INTERRUPTED",
    "EXIT_TERMINATED",
    "PREFECT_DEFAULTS",
    "Terminated",
    "build_parser",
    "main",
    "print_outcome",
    "progress_display",
    "renderer",
    "setup_logging",
]

log = logging.getLogger("microdisp")

#: Modules whose ``register(subparsers)`` adds a command, in --help order. A new command goes in
#: ``pipelines/cli/<name>.py`` and is listed here.
COMMANDS: tuple[str, ...] = (
    "pipelines.cli.run",
    "pipelines.cli.validate",
    "pipelines.cli.simulate",
    "pipelines.cli.plan",
    "pipelines.cli.acquire",
    "pipelines.cli.calibrate",
    "pipelines.cli.report",
    "pipelines.cli.uncertainty",
    "pipelines.cli.nightly",
    "pipelines.cli.serve",
)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    # One BLAS thread per process: the fits work on 5 × 5 systems and long vectors, where extra
    # BLAS threads only compete with the task runner's threads (measured: benchmarks/).
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 1
    with terminate_as_interrupt():
        try:
            code: int = handler(args)
        except Terminated:
            return _leave(_terminated(), console=argv is None)
        except KeyboardInterrupt:
            log.error("interrupted: no results folder was left half-written")
            return _leave(EXIT_INTERRUPTED, console=argv is None)
        except OSError as error:  # a full disk, a read-only folder, ...: one line, no traceback
            log.debug("I/O error", exc_info=True)
            where = f" ({error.filename})" if error.filename else ""
            return fail(f"{error.strerror or error}{where}")
        except sqlite3.Error as error:  # nightly's registry.sqlite: a full disk, a broken file
            log.debug("registry error", exc_info=True)
            where = getattr(error, "path", None) or "registry.sqlite in the --out folder"
            return fail(f"the run registry ({where}): {error}")
        except Exception as error:  # a bug: one line for the user, the traceback with -v
            log.debug("internal error", exc_info=True)
            if _SIGTERM_SEEN.is_set():  # raised inside a library that wrapped it (pydantic)
                return _leave(_terminated(), console=argv is None)
            return fail(
                f"internal error: {type(error).__name__}: {error} (run with -v for the traceback)"
            )
    if argv is None and _plain_process():
        _exit_now(code)
    return code


EXIT_INTERRUPTED, EXIT_TERMINATED = 128 + signal.SIGINT, 128 + signal.SIGTERM  # 130, 143


class Terminated(KeyboardInterrupt):
    """SIGTERM (timeout, systemd, docker stop), raised where SIGINT raises KeyboardInterrupt.

    A subclass of KeyboardInterrupt, so every clean-up that runs on Ctrl-C runs on SIGTERM too:
    the temporary results folder is removed, Prefect marks its flow run and stops its server.
    """


#: Set by the SIGTERM handler: a library may catch the exception it raises and raise its own
#: instead (measured: pydantic wrapped it in a PydanticSerializationError while Prefect started).
_SIGTERM_SEEN = threading.Event()


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    if _SIGTERM_SEEN.is_set():  # a second SIGTERM while unwinding: let the clean-up finish
        return
    _SIGTERM_SEEN.set()
    raise Terminated


def _leave(code: int, *, console: bool) -> int:
    """The exit code of an interrupted command; from the console script, leave at once when
    worker threads are still running.

    nightly's dataset threads are daemons, left running when SIGTERM or Ctrl-C unwinds the main
    thread (their datasets stay ``running`` in the registry and are retried, as after a kill).
    Letting the interpreter finalise under them crashed it: a thread inside a C extension
    (polars, numpy, SQLite, WeasyPrint) while modules are torn down (SIGSEGV in libpython, 2 of
    4 SIGTERMs on a 200-dataset inbox). Once the main thread's clean-up has run (temporary
    folders, the nightly lock, Prefect's server), the process ends here without finalising:
    the output is flushed, the logs are closed, nothing else is left to do.
    """
    others = [t for t in threading.enumerate() if t is not threading.main_thread() and t.is_alive()]
    if not console or not others:
        return code
    import multiprocessing

    for child in multiprocessing.active_children():  # figure workers of a report in flight
        child.terminate()
    for child in multiprocessing.active_children():
        child.join(5.0)
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


#: Modules whose presence means the command started a cluster or an in-process server: the
#: process then ends through the interpreter's normal shutdown (their own clean-up hooks).
_NEEDS_NORMAL_SHUTDOWN = ("distributed", "dask.distributed", "uvicorn")
#: Daemon threads whose owner stops them in an ``atexit`` hook, which :func:`_exit_now` runs:
#: Prefect's event-loop threads (prefect._internal.concurrency), left by every flow run.
_STOPPED_AT_EXIT = ("GlobalEventLoopThread", "RunSyncEventLoopThread")


def _plain_process() -> bool:
    """Whether nothing but the interpreter's own tear-down is left once the handler has
    returned: no Dask or in-process server, no worker processes, no live thread but the main
    one and Prefect's event loops (which its exit hooks stop; a ``run`` has stopped its
    temporary API server and drained its queues by then). The tear-down with Prefect loaded is
    0.9 s of a 16 s demo run (measured)."""
    if any(name in sys.modules for name in _NEEDS_NORMAL_SHUTDOWN):
        return False
    for thread in threading.enumerate():
        if thread is threading.main_thread() or not thread.is_alive():
            continue
        if not (thread.daemon and thread.name in _STOPPED_AT_EXIT and "prefect" in sys.modules):
            return False
    if "multiprocessing" in sys.modules:
        import multiprocessing

        if multiprocessing.active_children():
            return False
    return True


def _exit_now(code: int) -> NoReturn:
    """End a plain command's process once its results are written, without the interpreter's
    tear-down (0.2-0.5 s of freeing modules and arrays after a run; benchmarks/bench_cli.py).

    What the normal exit would still do is done first: the ``atexit`` hooks run (logging is
    shut down and its files closed, weakref finalizers such as temporary folders, filelock's
    release, polars' own hook), stdout and stderr are flushed; then :func:`os._exit`.
    """
    import atexit

    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    atexit._run_exitfuncs()  # the hooks of a normal exit, in their order (logging.shutdown ...)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def _terminated() -> int:
    log.error("terminated (SIGTERM): no results folder was left half-written")
    return EXIT_TERMINATED


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Handle SIGTERM as SIGINT while the command runs (main thread only; else a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _SIGTERM_SEEN.clear()
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class _VersionAction(argparse.Action):
    """``--version``: looks the installed version up only when asked (it costs ~0.1 s)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: object) -> None:
        super().__init__(
            option_strings, dest, nargs=0, default=argparse.SUPPRESS, help="show the version"
        )

    def __call__(self, parser: argparse.ArgumentParser, *args: object, **kwargs: object) -> None:
        from pipelines import __version__

        print(f"microdisp {__version__}")  # on stdout, as argparse's own version action does
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    """The ``microdisp`` parser with every command of :data:`COMMANDS` registered."""
    parser = UsageParser(
        prog="microdisp",
        description=(
            "In situ calibration of proximity sensors (probe base point O, beam direction t) "
            "from hexapod poses of a calibration plane, registration to the world frame by "
            "laser-tracker datum holes, 3-D microdisplacement monitoring and accuracy reports "
            "(Jia et al., Engineering 2021). Lengths in mm, errors in µm, angles in degrees."
        ),
        epilog=(
            "Start with: microdisp simulate /tmp/twin && microdisp run /tmp/twin --out reports. "
            + EXIT_CODES_TEXT
        ),
    )
    parser.add_argument("--version", action=_VersionAction)
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug details")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=UsageParser)
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
