"""``microdisp validate``: schemas and observability, no calibration."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
from numpy.typing import NDArray

from pipelines.iotools import Dataset, read_dataset, read_layout
from pipelines.positioners import LayoutError, SensorGeometry, check_layout, predicted_u
from pipelines.registration import Registration
from pipelines.run.positioners import positioner_members
from pipelines.run.record import Failure, resolve_settings
from pipelines.run.stages import register_sensor, validate_sensor

#: The u of a stage offset the layout check predicts for [µm]: U scales with it.
LAYOUT_READING_U_UM = 1.0


@dataclass(frozen=True)
class SensorCheck:
    sensor_id: str
    n_samples: int
    n_repeats: int
    problem: str  # empty when the sensor can be processed


@dataclass(frozen=True)
class PositionerCheck:
    """A positioner's layout before installation (docs/method.md §9): its model and the
    predicted standard uncertainty of each component per 1 µm of stage-offset u, or why not."""

    positioner: str
    n_sensors: int
    model: str
    gdop: float
    u_per_um: NDArray[np.float64] | None  # (6,) µm and µrad per µm of reading u; None: problem
    problem: str


@dataclass(frozen=True)
class ValidationSummary:
    dataset: Dataset
    sensors: tuple[SensorCheck, ...]
    positioners: tuple[PositionerCheck, ...] = ()

    @property
    def ok(self) -> bool:
        return not any(check.problem for check in self.sensors) and not (
            self.dataset.monitoring_error
        )


def validate_dataset(path: Path) -> ValidationSummary:
    """Read a dataset and decide, per sensor, whether a run could calibrate and register it.

    Raises
    ------
    InputError
        When a file is unreadable or structurally wrong (nothing could be done).
    """
    dataset = read_dataset(Path(path))
    settings = resolve_settings(dataset, None)
    counts = (
        dataset.poses.group_by("sensor_id")
        .agg(pl.len().alias("n"), pl.col("repeat").n_unique().alias("repeats"))
        .to_dict(as_series=False)
    )
    per_sensor = {
        sid: (n, r)
        for sid, n, r in zip(counts["sensor_id"], counts["n"], counts["repeats"], strict=True)
    }
    checks = []
    registrations: dict[str, Registration] = {}
    for sid in dataset.sensors:
        problems = []
        failure = validate_sensor(dataset, sid, settings)
        if failure is not None:
            problems.append(failure.message)
        registration = register_sensor(dataset, sid)
        if isinstance(registration, Failure):
            problems.append(registration.message)
        elif registration is not None:
            registrations[sid] = registration
        n, repeats = per_sensor.get(sid, (0, 0))
        checks.append(SensorCheck(sid, int(n), int(repeats), "; ".join(problems)))
    for sid, reason in dataset.invalid_sensors.items():
        checks.append(SensorCheck(sid, 0, 0, reason))
    return ValidationSummary(dataset, tuple(checks), positioner_checks(dataset, registrations))


def positioner_checks(
    dataset: Dataset, registrations: dict[str, Registration]
) -> tuple[PositionerCheck, ...]:
    """Each positioner of 3 or more sensors from the nominal geometry: sensors.csv's nominal
    CPCS O and t carried into the WCS by its station's datum-hole registration, the reading at
    mid-window, the target normals (default −t)."""
    out = []
    for name, ids in sorted(positioner_members(dataset).items()):
        geometry, missing = [], []
        for sid in ids:
            spec = dataset.sensors[sid]
            registration = registrations.get(sid)
            if (
                spec.nominal_origin_mm is None
                or spec.nominal_direction is None
                or registration is None
            ):
                missing.append(sid)
                continue
            rotation = registration.cpcs2wcs.rotation
            origin = rotation @ spec.nominal_origin_mm + registration.cpcs2wcs.translation_mm
            direction = rotation @ spec.nominal_direction
            normal = spec.target_normal if spec.target_normal is not None else -direction
            middle = 0.5 * (spec.range_min_mm + spec.range_max_mm)
            geometry.append(SensorGeometry(sid, origin, direction, normal, middle))
        if missing:
            problem = (
                f"cannot predict: sensor(s) {', '.join(missing)} lack nominal O/t in sensors.csv "
                "or datum holes to register them"
            )
            out.append(PositionerCheck(name, len(ids), "", float("nan"), None, problem))
            continue
        try:
            layout = check_layout(name, geometry, dataset.positioners.get(name))
        except LayoutError as error:
            out.append(PositionerCheck(name, len(ids), "", float("nan"), None, str(error)))
            continue
        u = predicted_u(layout, np.full(len(ids), LAYOUT_READING_U_UM))
        out.append(PositionerCheck(name, len(ids), layout.model, layout.gdop, u, ""))
    return tuple(out)


def planned_positioner_checks(
    request: Path, nominals: Mapping[str, tuple[NDArray[np.float64], NDArray[np.float64]]]
) -> tuple[PositionerCheck, ...]:
    """:func:`positioner_checks` for a plan request folder (``microdisp plan``): each sensor's
    nominal O and t as the plan takes them (sensors.csv or ``--nominal``), registered with the
    folder's datum holes; without them every positioner says it cannot predict."""
    dataset = read_layout(request)
    sensors = {
        sid: dataclasses.replace(
            spec,
            nominal_origin_mm=nominals[sid][0] if sid in nominals else spec.nominal_origin_mm,
            nominal_direction=nominals[sid][1] if sid in nominals else spec.nominal_direction,
        )
        for sid, spec in dataset.sensors.items()
    }
    dataset = dataclasses.replace(dataset, sensors=sensors)
    registrations = {}
    for sid in sensors:
        found = register_sensor(dataset, sid)
        if isinstance(found, Registration):
            registrations[sid] = found
    return positioner_checks(dataset, registrations)


def positioner_lines(checks: tuple[PositionerCheck, ...]) -> list[str]:
    """The layout check's lines for a terminal (``validate`` and ``plan``); none without
    positioners of 3 or more sensors."""
    if not checks:
        return []
    return [
        "positioners (nominal geometry, docs/method.md §9):",
        *(_positioner_line(check) for check in checks),
    ]


def _positioner_line(check: PositionerCheck) -> str:
    head = f"  {check.positioner:<12} {check.n_sensors} sensors"
    if check.u_per_um is None:
        return f"{head}  CANNOT DETERMINE ITS MOTION: {check.problem}"
    expanded = 2.0 * check.u_per_um
    text = f"dx {expanded[0]:.2f} dy {expanded[1]:.2f} dz {expanded[2]:.2f} µm"
    if check.model == "rigid":
        text += f", rx {expanded[3]:.2f} ry {expanded[4]:.2f} rz {expanded[5]:.2f} µrad"
    return f"{head}  {check.model}, GDOP {check.gdop:.2f}: U (k = 2) per µm of reading u: {text}"


def printable_id(sensor_id: str) -> str:
    """A sensor id as a terminal may show it: quoted and escaped when it is not plain text."""
    plain = sensor_id.isprintable() and sensor_id.isascii() and sensor_id == sensor_id.strip()
    return sensor_id if plain and sensor_id else repr(sensor_id)


def summarise_validation(summary: ValidationSummary) -> str:
    """A readable report for a terminal or a log."""
    ds = summary.dataset
    lines = [
        f"dataset {ds.manifest.dataset_id} ({ds.root})",
        f"  content hash {ds.content_hash}",
        f"  {len(ds.sensors)} sensors, {ds.poses.height} calibration samples accepted",
        "  datum holes: "
        + ("yes (results in WCS)" if ds.holes_wcs is not None else "none (results in CPCS)"),
        "  validation planes: "
        + ("yes" if ds.validation_planes is not None else "none (hold-out accuracy)"),
        "  monitoring: "
        + (
            f"WILL FAIL: {ds.monitoring_error}"
            if ds.monitoring_error
            else f"{len(ds.stages)} stages"
            if ds.stages and ds.monitoring_stream is not None
            else "none"
        ),
    ]
    if ds.quarantine:
        lines.append("quarantined rows (excluded, written to quarantine/ by a run):")
        lines += [f"  {q.table}: {q.rows.height} × {q.rule}" for q in ds.quarantine]
    for warning in ds.warnings:
        lines.append(f"warning: {warning}")
    lines.append("sensors:")
    for check in summary.sensors:
        verdict = "ok" if not check.problem else f"WILL FAIL: {check.problem}"
        lines.append(
            f"  {printable_id(check.sensor_id):<12} {check.n_samples:>7} samples, "
            f"{check.n_repeats} repeat(s)  {verdict}"
        )
    lines += positioner_lines(summary.positioners)
    lines.append(
        "verdict: " + ("every sensor can be processed" if summary.ok else "some sensors will fail")
    )
    return "\n".join(lines)
