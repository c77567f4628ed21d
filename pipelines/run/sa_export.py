"""The results folder's ``sa/``: each sensor's calibrated O, monitored point P and direction t
in WCS as SpatialAnalyzer ASCII files, to import into the SA job the tracker data came from.

Per method m (``weighted``, ``unweighted``, ``robust``), in the units of the tracker input
(dataset.toml ``[tracker] units``, mm by default):

- ``sa/points_<m>.txt``: collection ``microdisp-<m>``, group = sensor_id, targets ``O`` (the
  mean calibrated O over the repeats, repeatability.csv) and ``P`` = O + δ_ref t (Eq. 4), the
  point the sensor watches at the monitoring baseline reading δ_ref (when monitored);
- ``sa/vectors_<m>.txt``: collection ``microdisp-<m>``, group = sensor_id, target ``t``: O as
  the base point and t as the unit vector (I, J, K).

``sa/points.txt`` and ``sa/vectors.txt`` repeat each sensor's recommended method (run.json
``recommended``; the paper's weighted method where none was recommended) under collection
``microdisp``. Only registered sensors (WCS) are written; without any, ``sa/`` is not written.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pipelines.iotools import Dataset
from pipelines.iotools.sa_ascii import (
    SaPoint,
    SaVector,
    format_sa_points,
    format_sa_vectors,
    write_text_files,
)
from pipelines.run.record import METHODS, RunRecord


def _same(method: str, _sensor_id: str) -> str:
    """Every sensor's method is ``method``."""
    return method


def _xyz(values: np.ndarray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


def sa_points(record: RunRecord, method: Callable[[str], str], collection: str) -> list[SaPoint]:
    """O and, when monitored, P = O + δ_ref t (Eq. 4) of each registered sensor, WCS [mm], from
    the method ``method(sensor_id)``."""
    out: list[SaPoint] = []
    for (sid, m), params in sorted(record.parameters.items()):
        if m != method(sid) or params.origin_wcs_mm is None or params.direction_wcs is None:
            continue
        origin = np.asarray(params.origin_wcs_mm, dtype=np.float64)
        out.append(SaPoint(collection, sid, "O", _xyz(origin)))
        monitored = record.monitoring.get((sid, m))
        if monitored is not None and monitored.frame == "wcs":
            direction = np.asarray(params.direction_wcs, dtype=np.float64)
            point = origin + monitored.result.delta_ref_mm * direction  # P = O + δ t (Eq. 4)
            out.append(SaPoint(collection, sid, "P", _xyz(point)))
    return out


def sa_vectors(record: RunRecord, method: Callable[[str], str], collection: str) -> list[SaVector]:
    """t of each registered sensor as a vector based at O, WCS, from the method
    ``method(sensor_id)``."""
    return [
        SaVector(collection, sid, "t", _xyz(params.origin_wcs_mm), _xyz(params.direction_wcs))
        for (sid, m), params in sorted(record.parameters.items())
        if m == method(sid)
        and params.origin_wcs_mm is not None
        and params.direction_wcs is not None
    ]


def sa_exports(record: RunRecord, dataset: Dataset) -> dict[str, str]:
    """Relative path → SA ASCII text of the ``sa/`` files (module docstring); {} when no sensor
    is registered."""
    units = dataset.manifest.tracker.units
    note = [f"microdisp results of dataset {dataset.manifest.dataset_id}, WCS"]

    choices: list[tuple[str, Callable[[str], str], str, str]] = [
        (f"_{m}", functools.partial(_same, m), f"microdisp-{m}", f"method {m}") for m in METHODS
    ]
    choices.append(("", record.recommended_method, "microdisp", "each sensor's recommended method"))
    files: dict[str, str] = {}
    for suffix, method, collection, says in choices:
        points = sa_points(record, method, collection)
        if not points:
            continue
        comments = [*note, f"{says}: O (calibrated) and P = O + delta_ref t"]
        files[f"sa/points{suffix}.txt"] = format_sa_points(points, units, comments=comments)
        files[f"sa/vectors{suffix}.txt"] = format_sa_vectors(
            sa_vectors(record, method, collection), units, comments=[*note, f"{says}: t at O"]
        )
    return files


def write_sa_exports(folder: Path, record: RunRecord, dataset: Dataset) -> None:
    """Write :func:`sa_exports` into the results folder."""
    write_text_files(folder, sa_exports(record, dataset))
