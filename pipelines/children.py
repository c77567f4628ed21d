"""Child processes that die with their parent (no Prefect, no polars).

A server subprocess (Prefect's ephemeral API, ``prefect server start`` for ``schedule``) must not
outlive microdisp: an orphaned server keeps ~185 MB and holds the caller's stdout and stderr open,
so a caller that reads them to the end hangs. On a clean exit, SIGINT and SIGTERM the parent stops
its servers itself; for SIGKILL and crashes the kernel does it: :func:`die_with_parent` is a
``preexec_fn`` that asks Linux for SIGKILL when the parent goes (``prctl(PR_SET_PDEATHSIG)``).

``PR_SET_PDEATHSIG`` fires when the *thread* that forked the child ends, so a server must be
started from a thread that lives as long as the process (the main thread).

Servers run in a process group of their own (:func:`new_process_group_kwargs`) and are stopped
as a group (:func:`stop_process_group`), through POSIX calls where they exist and Windows'
CREATE_NEW_PROCESS_GROUP, CTRL_BREAK_EVENT, ``taskkill /T`` and TerminateProcess where not.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from typing import Any

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _libc_prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)  # this process's symbols: libc is among them
    except OSError:
        return None
    prctl: Callable[..., int] | None = getattr(libc, "prctl", None)
    return prctl


def die_with_parent_hook() -> Callable[[], None] | None:
    """A ``preexec_fn`` for :class:`subprocess.Popen` that ties the child's life to this process.

    None where the platform has no ``PR_SET_PDEATHSIG`` (the caller then relies on its own
    cleanup at exit and on signals).
    """
    prctl = _libc_prctl()
    if prctl is None:
        return None
    parent = os.getpid()

    def die_with_parent() -> None:  # runs in the child, between fork and exec
        prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(1)

    return die_with_parent


def die_with_parent_now() -> None:
    """Tie this (already started) process's life to its parent: a worker pool's ``initializer``.

    A report's figure workers block on their task queue, whose write end they hold themselves,
    so they never see microdisp go; without this they would live on as orphans (and keep
    multiprocessing's resource tracker alive) after a SIGKILL of microdisp.
    """
    prctl = _libc_prctl()
    if prctl is None:
        return
    prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() == 1:  # the parent died before prctl took effect: we were re-parented
        os._exit(1)


#: How long a stopped process group has to exit after the polite signal before it is killed [s].
STOP_TIMEOUT_S = 15.0


def posix_groups() -> bool:
    """Whether this platform has POSIX process groups (``os.killpg``); not on Windows."""
    return hasattr(os, "killpg") and hasattr(signal, "SIGKILL")


def new_process_group_kwargs() -> dict[str, Any]:
    """:class:`subprocess.Popen` keyword arguments that start the child in a group of its own,
    so that it and its children can be stopped together: a new session on POSIX, a new process
    group on Windows (``CREATE_NEW_PROCESS_GROUP``, which also lets it receive CTRL_BREAK)."""
    if posix_groups():
        return {"start_new_session": True}
    flag = getattr(subprocess, "CREATE_NEW_PROCESS_GROUP", 0x00000200)
    return {"creationflags": flag}


def stop_process_group(
    process: subprocess.Popen[Any], *, timeout_s: float = STOP_TIMEOUT_S
) -> None:
    """Stop the process group ``process`` leads: politely, then by force after ``timeout_s``.

    POSIX: SIGTERM to the group (``os.killpg``), then SIGKILL. Windows (no ``killpg``, no
    SIGKILL): CTRL_BREAK_EVENT to the group (``CREATE_NEW_PROCESS_GROUP`` children receive it;
    else ``terminate()``), then ``taskkill /T /F`` of the process tree and ``kill()``
    (TerminateProcess).
    """
    if process.poll() is not None:
        return
    if posix_groups():
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGTERM)
    else:
        brk = getattr(signal, "CTRL_BREAK_EVENT", None)
        with contextlib.suppress(ProcessLookupError, OSError):
            if brk is not None:
                process.send_signal(brk)
            else:
                process.terminate()
    try:
        process.wait(timeout=timeout_s)
        return
    except subprocess.TimeoutExpired:
        pass
    if posix_groups():
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
    else:
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            subprocess.run(
                ["taskkill", "/PID", str(process.pid), "/T", "/F"],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                timeout=timeout_s,
                check=False,
            )
        with contextlib.suppress(ProcessLookupError, OSError):
            process.kill()
    process.wait(timeout=timeout_s)
