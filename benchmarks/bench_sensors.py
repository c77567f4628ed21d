"""Validate and calibrate time against the sensor count: 6 vs 48 sensors (a script, not a test).

Run:  .venv/bin/python benchmarks/bench_sensors.py [--copies 8]

Data: data/demo (the twin's six sensors, 3 repeats) and the same dataset with every sensor copied
``--copies`` times under new ids (``SP1`` → ``SP1.k``), written to a temporary folder. Every
sensor-keyed table is copied, so each copy is a full sensor with its own poses, plane, datum holes,
validation and monitoring. Reported: wall time of the validate and calibrate stages (sequential,
no Prefect; median of 3 runs for 6 sensors, 1 run for the large set) and their ratio. Linear work
gives a ratio equal to the sensor ratio; the pose table is partitioned once per dataset
(Dataset.pose_runs), so no job filters the whole table.
"""

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import polars as pl

from pipelines.iotools import read_dataset
from pipelines.run.record import resolve_settings
from pipelines.run.stages import calibrate_job, calibration_jobs, validate_sensor

DEMO = Path(__file__).resolve().parents[1] / "data" / "demo"


def replicate(source: Path, target: Path, copies: int) -> int:
    """Copy a dataset with every sensor repeated ``copies`` times; returns the sensor count."""
    shutil.copytree(source, target)
    for path in sorted(target.rglob("*.csv")):
        frame = pl.read_csv(path, infer_schema=False)
        if "sensor_id" not in frame.columns:
            continue
        parts = [
            frame.with_columns(pl.col("sensor_id") + (f".{k}" if k else "")) for k in range(copies)
        ]
        pl.concat(parts).write_csv(path)
    return pl.read_csv(target / "sensors.csv").height


def stage_times(folder: Path) -> tuple[float, float]:
    """Wall time [s] of validate (every sensor) and calibrate (every job), sequential."""
    dataset = read_dataset(folder)
    settings = resolve_settings(dataset, None)
    began = time.perf_counter()
    for sensor_id in dataset.sensors:
        validate_sensor(dataset, sensor_id, settings)
    validated = time.perf_counter()
    for job in calibration_jobs(dataset):
        calibrate_job(dataset, job, settings)
    return validated - began, time.perf_counter() - validated


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int, default=8, help="copies of each demo sensor")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="microdisp-bench-sensors-") as tmp:
        small = replicate(DEMO, Path(tmp) / "small", 1)
        large = replicate(DEMO, Path(tmp) / "large", args.copies)
        runs_small = [stage_times(Path(tmp) / "small") for _ in range(3)]
        v_small = statistics.median(r[0] for r in runs_small)
        c_small = statistics.median(r[1] for r in runs_small)
        v_large, c_large = stage_times(Path(tmp) / "large")
    ratio = large / small
    print(f"sensors: {small} vs {large} (ratio {ratio:.0f})")
    print(f"validate : {v_small:7.3f} s vs {v_large:7.3f} s  ratio {v_large / v_small:5.1f}")
    print(f"calibrate: {c_small:7.3f} s vs {c_large:7.3f} s  ratio {c_large / c_small:5.1f}")
    print(f"linear growth would be a ratio of {ratio:.0f}")


if __name__ == "__main__":
    main()
