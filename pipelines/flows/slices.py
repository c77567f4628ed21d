"""One sensor's part of a dataset, for a task that runs in another process (``--runner dask``).

A per-sensor task that is handed the whole :class:`~pipelines.iotools.Dataset` pickles all of it
(and its cached pose partitions) once per task: 67 MiB × 48 sensors = 3.1 GiB for a 48-sensor
fleet. :func:`sensor_slices` cuts the dataset once into per-sensor datasets that hold only what
the sensor's own stages read (validate, calibrate, register, accuracy:
``pipelines.run.process_sensor``): its row of sensors.csv, its poses, datum holes in WCS,
validation planes and readings, quarantined rows, linearity table and plane; the shared parts
(the manifest, CPCS datum holes, stages) are kept. The monitoring stream is left out: the
monitoring stage runs in the flow's own process, which reads the stream once for every sensor.
:func:`sensor_batches` cuts the sensors into the batches that are one task each. No Prefect here.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import replace

import polars as pl

from pipelines.iotools import Dataset
from pipelines.iotools.tables import QuarantinedRows


def _by_sensor(frame: pl.DataFrame | None, sensor_ids: Sequence[str]) -> dict[str, pl.DataFrame]:
    """A table partitioned by sensor_id (one pass), with an empty part for absent sensors."""
    if frame is None:
        return {}
    parts = {
        str(key[0]): part
        for key, part in frame.partition_by("sensor_id", as_dict=True, maintain_order=True).items()
    }
    empty = frame.clear()
    return {sid: parts.get(sid, empty) for sid in sensor_ids}


def _quarantine_of(
    quarantine: tuple[QuarantinedRows, ...], sensor_id: str
) -> tuple[QuarantinedRows, ...]:
    """The quarantined rows of one sensor (entries of tables without sensor_id kept whole)."""
    out = []
    for entry in quarantine:
        if "sensor_id" not in entry.rows.columns:
            out.append(entry)
            continue
        rows = entry.rows.filter(pl.col("sensor_id") == sensor_id)
        if rows.height:
            out.append(replace(entry, rows=rows))
    return tuple(out)


def sensor_slices(dataset: Dataset, sensor_ids: Sequence[str]) -> dict[str, Dataset]:
    """sensor_id → a Dataset with that sensor's rows only (module docstring).

    Each slice gives ``process_sensor`` the same result as the whole dataset for that sensor
    (``tests/flows/test_slices.py``). Tables are partitioned once, not filtered per sensor.
    """
    poses = _by_sensor(dataset.poses, sensor_ids)
    holes = _by_sensor(dataset.holes_wcs, sensor_ids)
    planes = _by_sensor(dataset.validation_planes, sensor_ids)
    readings = _by_sensor(dataset.validation_readings, sensor_ids)
    out: dict[str, Dataset] = {}
    for sid in sensor_ids:
        out[sid] = replace(
            dataset,
            sensors={k: v for k, v in dataset.sensors.items() if k == sid},
            poses=poses[sid],
            planes={k: v for k, v in dataset.planes.items() if k in (sid, None)},
            holes_wcs=holes.get(sid),
            validation_planes=planes.get(sid),
            validation_readings=readings.get(sid),
            monitoring_stream=None,
            quarantine=_quarantine_of(dataset.quarantine, sid),
            plane_errors={k: v for k, v in dataset.plane_errors.items() if k == sid},
            plane_points={k: v for k, v in dataset.plane_points.items() if k in (sid, None)},
            linearity={k: v for k, v in dataset.linearity.items() if k == sid},
        )
    return out


def sliced_work[T](
    fn: Callable[[str], T], sensor_ids: Sequence[str], **keywords: object
) -> list[Callable[[str], T]]:
    """Per sensor, ``fn`` with the whole dataset replaced by that sensor's slice.

    ``fn`` is the sensors stage's work, ``functools.partial(process_sensor, dataset, settings,
    started)`` (pipelines.run.sensors); ``keywords`` are added to it (``with_uncertainty=True``:
    the sensor's uncertainty is computed with its work). A callable of another shape is
    returned unchanged for every sensor (it then carries whatever it closes over, and is given
    no keywords).
    """
    if not (isinstance(fn, functools.partial) and fn.args and isinstance(fn.args[0], Dataset)):
        return [fn for _ in sensor_ids]
    slices = sensor_slices(fn.args[0], sensor_ids)
    given = {**fn.keywords, **keywords}
    return [functools.partial(fn.func, slices[sid], *fn.args[1:], **given) for sid in sensor_ids]


#: Per worker thread of a Dask cluster, how many batches of sensors the sensors stage makes
#: (:func:`sensor_batches`): a few, so a slow batch does not leave the other workers idle at the
#: end, and not one per sensor: each batch is one Prefect task run, and a task run costs its
#: submission in the command's process and its states on the worker (about 0.2 s and 0.25 s
#: each on a loaded 2-core machine, against 0.15–0.3 s of compute per demo sensor).
BATCHES_PER_WORKER_THREAD = 4


def sensor_batches(sensor_ids: Sequence[str], worker_threads: int) -> list[list[str]]:
    """The sensors cut into contiguous batches, in order, for ``worker_threads`` Dask threads.

    ``min(len(sensor_ids), BATCHES_PER_WORKER_THREAD × worker_threads)`` batches (at least one
    thread is assumed), their sizes differing by at most one, the larger first; joined in
    order they give ``sensor_ids`` back. A cluster with as many threads as sensors gets one
    sensor per batch.
    """
    ids = list(sensor_ids)
    if not ids:
        return []
    count = min(len(ids), BATCHES_PER_WORKER_THREAD * max(1, worker_threads))
    size, extra = divmod(len(ids), count)
    out: list[list[str]] = []
    start = 0
    for index in range(count):
        stop = start + size + (1 if index < extra else 0)
        out.append(ids[start:stop])
        start = stop
    return out
