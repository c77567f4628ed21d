"""What runs one dataset: ingest, the per-sensor stages, uncertainty, conformity, the results
tables, run.json and the report, written once against an executor (plain or Prefect).

The package imports only downwards, its types at the bottom:

``record`` (the run's types) → ``context`` (executor, progress, timings, outcome) → ``stages``
(per-sensor stages) → ``uncertainty`` → ``conformity`` → ``pose_design`` → ``tables`` →
``run_json`` → ``orchestrate`` (:func:`run_dataset`) → ``validate`` (``microdisp validate``).

This module is the face: callers import :func:`run_dataset`, :class:`RunOutcome`, the progress
types and the exit codes from here.
"""

from pipelines.run.context import (
    EXIT_NOTHING_DONE,
    EXIT_OK,
    EXIT_SOME_FAILED,
    PLAIN,
    Executor,
    LogProgress,
    Progress,
    RunOutcome,
)
from pipelines.run.orchestrate import process_sensor, run_dataset

__all__ = [
    "EXIT_NOTHING_DONE",
    "EXIT_OK",
    "EXIT_SOME_FAILED",
    "PLAIN",
    "Executor",
    "LogProgress",
    "Progress",
    "RunOutcome",
    "process_sensor",
    "run_dataset",
]
