"""The dataset folder ``microdisp acquire`` writes: the request's files plus the measured log.

The request folder (dataset.toml, sensors.csv, calibration/plane.*, datum holes, …) is copied as
it is, except calibration/poses.* (the acquisition writes it); calibration/poses.csv is then
rewritten from the journal after every session (complete or interrupted), atomically, sorted by
sensors.csv order, repeat and sample, with the measured (``POS?``) pose.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import polars as pl

from pipelines.errors import InputError
from pipelines.iotools.files import MANIFEST
from pipelines.iotools.results import write_table

POSES_CSV = "calibration/poses.csv"
POSE_COLUMNS = ("alpha_deg", "beta_deg", "gamma_deg", "l_mm", "m_mm", "n_mm")


def sensor_order(request_dir: Path) -> list[str]:
    """Sensor ids in sensors.csv order (the DAQ channel of a sensor is its row, from 1)."""
    path = request_dir / "sensors.csv"
    if not path.is_file():
        raise InputError(f"{path} does not exist: the request folder needs sensors.csv")
    frame = pl.read_csv(path, columns=["sensor_id"], schema_overrides={"sensor_id": pl.String})
    return [str(s) for s in frame["sensor_id"]]


def prepare_dataset(request_dir: Path, out_dir: Path, journal_path: Path) -> bool:
    """Copy the request into ``out_dir`` unless resuming; True when resuming a journal."""
    if journal_path.is_file():
        return True
    if out_dir.exists() and any(out_dir.iterdir()):
        raise InputError(
            f"{out_dir} exists and holds no acquisition journal: refusing to write into it"
        )
    if not (request_dir / MANIFEST).is_file():
        raise InputError(f"{request_dir} is not a request folder: {MANIFEST} is missing")
    out_dir.mkdir(parents=True, exist_ok=True)
    for path in sorted(request_dir.rglob("*")):
        relative = path.relative_to(request_dir)
        if path.is_dir() or relative.parts[0] == "acquisition":
            continue
        if relative.parent.as_posix() == "calibration" and relative.stem == "poses":
            continue
        target = out_dir / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target)
    return False


def write_acquired_poses(
    records: Sequence[dict[str, Any]], sensors: Sequence[str], out_dir: Path
) -> Path:
    """calibration/poses.csv from the journal's pose records (module docstring)."""
    rank = {sid: i for i, sid in enumerate(sensors)}
    rows = sorted(records, key=lambda r: (rank[r["sensor_id"]], r["repeat"], r["sample"]))
    columns: dict[str, Any] = {
        "sensor_id": pl.Series([r["sensor_id"] for r in rows], dtype=pl.String),
        "repeat": pl.Series([int(r["repeat"]) for r in rows], dtype=pl.Int64),
        "sample": pl.Series([int(r["sample"]) for r in rows], dtype=pl.Int64),
    }
    for i, name in enumerate(POSE_COLUMNS):
        columns[name] = pl.Series([float(r["measured"][i]) for r in rows], dtype=pl.Float64)
    columns["delta_mm"] = pl.Series([float(r["delta_mm"]) for r in rows], dtype=pl.Float64)
    target = out_dir / POSES_CSV
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_name(".poses.csv.tmp")
    write_table(pl.DataFrame(columns), temporary)
    temporary.replace(target)
    return target
