"""The loop plan → acquire → run on the twin, through the CLI, against the truth (issue 9).

Lighter than benchmarks/planned_vs_grid.py (20 seeds × 4 sensors, the issue's figures): two seeds
× six sensors of the `planning` scenario (reading and hexapod noise, plane form error, no
non-linearity). Tolerances: the issue's targets with a margin for the fewer repeats — RMS over
12 sensor runs estimates an SD to about ±20 %.
"""

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.cli import main

O_RMS_LIMIT_UM = 2.5 * 1.2  # ±3°: issue target 2.5 µm per axis, +20 % for 12 runs
T_RMS_LIMIT_DEG = 0.08 * 1.2  # ±3°: issue target 0.08°
SEEDS = (41, 42)


def _errors(results: Path, truth_file: Path) -> np.ndarray:
    truth = json.loads(truth_file.read_text())["sensors"]
    cal = pl.read_csv(results / "calibration.csv").filter(
        (pl.col("frame") == "cpcs") & (pl.col("method") == "weighted")
    )
    rows = []
    for row in cal.iter_rows(named=True):
        t_true = np.array(truth[row["sensor_id"]]["direction_cpcs"])
        o = np.array([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]])
        error_um = (o - np.array(truth[row["sensor_id"]]["origin_cpcs_mm"])) * 1e3
        t = np.array([row["t_x"], row["t_y"], row["t_z"]])
        angle = np.degrees(np.arccos(np.clip(t @ t_true, -1.0, 1.0)))
        rows.append([*error_um, angle])
    return np.array(rows)


@pytest.mark.slow
def test_planned_loop_reaches_the_issue_targets_at_3_degrees(tmp_path: Path) -> None:
    errors = []
    for seed in SEEDS:
        grid, plan, acquired = tmp_path / f"g{seed}", tmp_path / f"p{seed}", tmp_path / f"a{seed}"
        args = ["--scenario", "planning", "--seed", str(seed)]
        assert main(["simulate", str(grid), *args]) == 0
        assert (
            main(["run", str(grid), "--out", str(tmp_path / "r"), "--no-prefect", "--no-report"])
            == 0
        )
        nominal = tmp_path / "r" / "planning" / "calibration.csv"
        assert (
            main(
                [
                    "plan",
                    str(grid),
                    "--out",
                    str(plan),
                    "--poses",
                    "2500",
                    "--max-tilt-deg",
                    "3",
                    "--nominal",
                    str(nominal),
                    "--no-curve",
                ]
            )
            == 0
        )
        assert main(["simulate", str(acquired), *args, "--plan", str(plan)]) == 0
        out = tmp_path / "rp"
        assert main(["run", str(acquired), "--out", str(out), "--no-prefect", "--no-report"]) == 0
        errors.append(_errors(out / "planning-planned", tmp_path / f"a{seed}.truth.json"))
    rms = np.sqrt(np.mean(np.vstack(errors) ** 2, axis=0))
    assert np.all(rms[:3] <= O_RMS_LIMIT_UM), rms
    assert rms[3] <= T_RMS_LIMIT_DEG, rms
