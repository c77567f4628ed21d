"""The local Dask cluster of ``microdisp run --runner dask``, started while Prefect's server boots.

A ``distributed.LocalCluster`` of 2 worker processes takes about 2.7 s to start here, and each
worker then imports what the first task it unpickles needs (prefect's task engine and the
pipeline: about 5.5 s, both workers at once on a loaded 2-core machine). Started by the
task runner at the first sensor task, those 8 s were spent inside the sensors stage, before
any fit. :class:`LocalClusterStart` starts the cluster in a background thread and has every
worker import those modules (:data:`WORKER_MODULES`) at once, so that both happen while the
command waits for its temporary API server and reads the dataset; the flow's
``DaskTaskRunner`` then connects to the cluster's address, and the command closes the cluster
when the flow has ended.
"""

from __future__ import annotations

import importlib
import os
import threading
from typing import Any

#: What a worker imports before its first task (the modules the pickled sensor task refers to).
WORKER_MODULES = ("pipelines.flows.dataset", "prefect.task_engine", "pipelines.run.orchestrate")


def warm_worker() -> None:
    """Import :data:`WORKER_MODULES` in this (worker) process."""
    for name in WORKER_MODULES:
        importlib.import_module(name)


def default_workers() -> int:
    """The local cluster's worker processes: the CPU count, at most 8."""
    return max(1, min(os.cpu_count() or 1, 8))


class LocalClusterStart:
    """A ``distributed.LocalCluster`` (``n_workers`` processes, one thread each) being started
    in a background thread, its workers warmed (:func:`warm_worker`).

    :meth:`address` waits for it and gives its scheduler's address (raising what the start
    raised); :meth:`close` closes it (waiting for the start first). Use it as a context manager.
    """

    def __init__(self, n_workers: int | None = None) -> None:
        self.n_workers = n_workers or default_workers()
        self._cluster: Any = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._start, name="microdisp-dask-start")
        self._thread.start()

    def _start(self) -> None:
        try:
            from distributed import Client, LocalCluster

            self._cluster = LocalCluster(  # type: ignore[no-untyped-call]
                n_workers=self.n_workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
            with Client(self._cluster) as client:  # type: ignore[no-untyped-call]
                client.run(warm_worker)
        except BaseException as error:  # handed to the caller by address()
            self._error = error

    def address(self) -> str:
        """The scheduler's address, once the cluster runs and its workers are warm."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        return str(self._cluster.scheduler_address)

    def close(self) -> None:
        """Close the cluster (its workers and scheduler)."""
        self._thread.join()
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> LocalClusterStart:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
