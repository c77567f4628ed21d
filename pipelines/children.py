"""Child processes that die with their parent (no Prefect, no polars).

A server subprocess (Prefect's ephemeral API, ``prefect server start`` for ``schedule``) must not
outlive microdisp: an orphaned server keeps ~185 MB and holds the caller's stdout and stderr open,
so a caller that reads them to the end hangs. On a clean exit, SIGINT and SIGTERM the parent stops
its servers itself; for SIGKILL and crashes the kernel does it: :func:`die_with_parent` is a
``preexec_fn`` that asks Linux for SIGKILL when the parent goes (``prctl(PR_SET_PDEATHSIG)``).

``PR_SET_PDEATHSIG`` fires when the *thread* that forked the child ends, so a server must be
started from a thread that lives as long as the process (the main thread).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Callable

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
