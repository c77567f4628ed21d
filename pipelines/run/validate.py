"""``microdisp validate``: schemas and observability, no calibration."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import polars as pl

from pipelines.iotools import Dataset, read_dataset
from pipelines.run.record import Failure, resolve_settings
from pipelines.run.stages import register_sensor, validate_sensor


@dataclass(frozen=True)
class SensorCheck:
    sensor_id: str
    n_samples: int
    n_repeats: int
    problem: str  # empty when the sensor can be processed


@dataclass(frozen=True)
class ValidationSummary:
    dataset: Dataset
    sensors: tuple[SensorCheck, ...]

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
    for sid in dataset.sensors:
        problems = []
        failure = validate_sensor(dataset, sid, settings)
        if failure is not None:
            problems.append(failure.message)
        registration = register_sensor(dataset, sid)
        if isinstance(registration, Failure):
            problems.append(registration.message)
        n, repeats = per_sensor.get(sid, (0, 0))
        checks.append(SensorCheck(sid, int(n), int(repeats), "; ".join(problems)))
    for sid, reason in dataset.invalid_sensors.items():
        checks.append(SensorCheck(sid, 0, 0, reason))
    return ValidationSummary(dataset, tuple(checks))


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
    lines.append(
        "verdict: " + ("every sensor can be processed" if summary.ok else "some sensors will fail")
    )
    return "\n".join(lines)
