"""What the positioners add to a run (a script, not a test): temperature compensation and the
positioner solve against the whole run, on a 52-sensor dataset.

Run:  .venv/bin/python benchmarks/bench_positioners.py [--copies 4]

Data: the twin's ``positioners`` scenario (13 sensors on 3 positioners, temperatures) with every
sensor, probe and positioner copied ``--copies`` times under new names (``SP.x`` → ``SP.x.ck``,
positioner ``SP`` → ``SP.ck``), written to a temporary folder; 4 copies give 52 sensors on 12
positioners. Reported: the run's wall time (sequential, no Prefect, no report) and the seconds
of its ``temperature`` and ``positioners`` stages (run.json ``timings_s``), and their share. The
target: the positioners add at most 10 % to the run.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import polars as pl

from pipelines.run import run_dataset
from pipelines.simulation import SCENARIOS, simulate, write_dataset

#: The share of the run the positioners may take [-].
TARGET_SHARE = 0.10


def replicate(folder: Path, copies: int) -> int:
    """Copy every sensor-, probe- and positioner-keyed row ``copies`` times; the sensor count."""
    renames = ("sensor_id", "probe_id", "temp_probe", "positioner")
    for path in sorted(folder.rglob("*.csv")):
        frame = pl.read_csv(path, infer_schema_length=10_000)
        keyed = [c for c in renames if c in frame.columns]
        if not keyed:
            continue
        parts = [
            frame.with_columns(pl.col(c) + f".c{k}" for c in keyed) if k else frame
            for k in range(copies)
        ]
        pl.concat(parts).write_csv(path)
    return pl.read_csv(folder / "sensors.csv").height


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int, default=4)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_dataset(simulate(SCENARIOS["positioners"], 3), Path(tmp) / "positioners")
        n_sensors = replicate(folder, args.copies)
        began = time.perf_counter()
        outcome = run_dataset(folder, Path(tmp) / "out")
        wall = time.perf_counter() - began
        assert outcome.results_dir is not None, outcome.message
        timings = json.loads((outcome.results_dir / "run.json").read_text("utf-8"))["timings_s"]
        rows = pl.read_csv(outcome.results_dir / "positioners.csv").height
    print(outcome.message)
    print(f"positioners.csv: {rows} rows")
    added = timings.get("temperature", 0.0) + timings.get("positioners", 0.0)
    share = added / (wall - added)
    print(f"{n_sensors} sensors: run {wall:.1f} s wall")
    print(
        f"temperature {timings.get('temperature', 0.0):.3f} s + positioners "
        f"{timings.get('positioners', 0.0):.3f} s = {added:.3f} s: adds {100 * share:.1f} % "
        f"to the run without them (target ≤ {100 * TARGET_SHARE:.0f} %)"
    )


if __name__ == "__main__":
    main()
