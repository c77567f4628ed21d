"""Nightly operation: inbox scanning, idempotent reruns, the run registry, drift, the schedule.

Layout (pure logic apart from I/O):

- ``settings``  — :class:`NightlySettings`, every threshold and interval in one frozen object.
- ``inbox``     — find dataset folders, decide whether each is ready (settle rule or READY marker),
  content hashes.
- ``plan``      — pure: which ready datasets to process, given what the registry already holds.
- ``registry``  — the embedded SQLite run registry (WAL mode) under ``<out>/registry.sqlite``.
- ``results``   — read the per-dataset results folder into registry rows.
- ``drift``     — pure: shifts of O [µm] and t [deg] against the previous run and the median of the
  last N runs, thresholds from pooled repeatability.
- ``runner``    — one nightly run over an inbox, with an injectable per-dataset ``process``
  callable.
- ``server``    — start and stop a local ``prefect server`` for ``microdisp schedule`` (no prefect
  import: it is a subprocess).
- ``cli``       — the ``nightly`` and ``schedule`` sub-commands of ``microdisp``.

Nothing in this package imports prefect; the Prefect flow is ``pipelines.flows.nightly``.
"""
