"""End to end on digital-twin datasets: files in, the twin's truth out, within stated tolerances.

One test runs the real Prefect flow under ``prefect_test_harness`` (a temporary server, ~10 s to
start); the statistical test runs the same orchestration without Prefect (``pipelines.run``).
"""

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.run import EXIT_OK, run_dataset
from pipelines.run.record import METHODS
from pipelines.simulation import SCENARIOS, simulate
from pipelines.simulation.writer import write_dataset

# Noise-free twin: the fit is exact up to the solver's convergence and float rounding.
ATOL_ORIGIN_UM = 0.01
ATOL_DIRECTION_DEG = 1e-5
ATOL_DISPLACEMENT_UM = 0.01
# Noise-only twin: an error beyond 5 standard deviations of the fit's own covariance (Gaussian,
# p < 6e-7 per component) means the uncertainty or the fit is wrong.
K_SIGMA = 5.0

# dataset.md, "Results: what run writes": required columns per file.
REQUIRED_COLUMNS = {
    "calibration.csv": "sensor_id, repeat, method, frame, o_x_mm, o_y_mm, o_z_mm, t_x, t_y, t_z, "
    "residual_rms_um, n_samples, epsilon_um",
    "accuracy.csv": "sensor_id, method, n, min_um, q1_um, median_um, q3_um, max_um, rms_um",
    "repeatability.csv": "sensor_id, method, n_repeats, o_x_mm, o_y_mm, o_z_mm, t_x, t_y, t_z, "
    "sd_o_x_um, sd_o_y_um, sd_o_z_um, sd_t_deg",
    "monitoring.csv": "sensor_id, positioner, stage, d_min_um, d_max_um, dx_um, dy_um, dz_um",
}


def make_twin(tmp_path: Path, scenario: str, seed: int, **changes: object) -> tuple[Path, dict]:  # type: ignore[type-arg]
    chosen = replace(SCENARIOS[scenario], **changes) if changes else SCENARIOS[scenario]
    folder = write_dataset(simulate(chosen, seed), tmp_path / "inbox" / scenario)
    truth = json.loads((folder.parent / f"{folder.name}.truth.json").read_text())
    return folder, truth


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))


def check_recovery(
    table: pl.DataFrame,
    truth: dict,
    frame: str,
    atol_origin_um: float,
    atol_direction_deg: float,  # type: ignore[type-arg]
) -> None:
    for row in table.filter(pl.col("frame") == frame).iter_rows(named=True):
        sensor = truth["sensors"][row["sensor_id"]]
        origin = np.array([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]])
        direction = np.array([row["t_x"], row["t_y"], row["t_z"]])
        error_um = np.abs(origin - np.array(sensor[f"origin_{frame}_mm"])) * 1e3
        assert error_um.max() < atol_origin_um, (row["sensor_id"], row["method"], frame, error_um)
        assert angle_deg(direction, np.array(sensor[f"direction_{frame}"])) < atol_direction_deg


def recorded_runs(expected: int, timeout_s: float = 30.0) -> dict[str, object]:
    """Task-run names, flow-run names, artifacts and log lines the Prefect server recorded.

    The server records task runs from events, asynchronously: poll until ``expected`` sensor
    tasks are there.
    """
    from prefect.client.orchestration import get_client

    deadline = time.monotonic() + timeout_s
    names: list[str] = []
    with get_client(sync_client=True) as client:
        while time.monotonic() < deadline:
            names = [run.name for run in client.read_task_runs(limit=200)]
            if sum(n.startswith("calibrate-") for n in names) >= expected:
                break
            time.sleep(0.5)
        flow_runs = [run.name for run in client.read_flow_runs(limit=20)]
        artifacts = {a.key: a for a in client.read_artifacts(limit=50) if a.key}
        logs = [entry.message for entry in client.read_logs(limit=200)]
    return {"tasks": names, "flows": flow_runs, "artifacts": artifacts, "logs": logs}


@pytest.mark.prefect
@pytest.mark.slow
def test_prefect_flow_recovers_the_twin_exactly_and_writes_every_file(tmp_path: Path) -> None:
    from prefect.testing.utilities import prefect_test_harness

    from pipelines.flows.dataset import (
        drain_prefect,
        process_dataset,
        read_ahead,
        using_read_ahead,
    )

    folder, truth = make_twin(tmp_path, "noise-free", seed=11, pivot_mm=(15.0, -60.0, 110.0))
    # as `microdisp run` does: the folder read while the server boots, handed to the ingest task
    ahead = read_ahead(folder)
    with prefect_test_harness(server_startup_timeout=90), using_read_ahead(ahead):
        outcome = process_dataset(folder, tmp_path / "reports")
        drain_prefect()
        recorded = recorded_runs(expected=6)
    # one named task per sensor (all its repeats and methods), the sensor in the run name
    task_runs: list[str] = recorded["tasks"]  # type: ignore[assignment]
    calibrations = sorted(n for n in task_runs if n.startswith("calibrate-"))
    assert calibrations == sorted(f"calibrate-{sid}" for sid in truth["sensors"]), task_runs
    assert {"ingest", "write"} <= set(task_runs)
    assert "monitor-SP1" in task_runs
    # the flow run says the dataset; artifacts hold the per-sensor table and the verdict
    flow_runs: list[str] = recorded["flows"]  # type: ignore[assignment]
    assert any(name.startswith(f"{truth['dataset_id']}-") for name in flow_runs), flow_runs
    artifacts: dict[str, object] = recorded["artifacts"]  # type: ignore[assignment]
    key = "microdisp-" + truth["dataset_id"].lower()
    assert {key, f"{key}-sensors", f"{key}-report"} <= set(artifacts), sorted(artifacts)
    assert "(file://" in str(artifacts[f"{key}-report"].data)  # type: ignore[attr-defined]
    assert str(artifacts[f"{key}-report"].data).endswith("/report.pdf)")  # type: ignore[attr-defined]
    verdict = str(artifacts[key].data)  # type: ignore[attr-defined]
    assert "6 of 6 sensors calibrated" in verdict and "report.pdf" in verdict
    table = artifacts[f"{key}-sensors"].data  # type: ignore[attr-defined]
    assert "rms_weighted_um" in str(table) and "SP1" in str(table)
    assert "verdict" in str(table) and "pass" in str(table) and "U_um" in str(table), table
    # the microdisp logger's lines are in the flow run's log
    logs: list[str] = recorded["logs"]  # type: ignore[assignment]
    assert any("sensors: 6 item(s)" in line for line in logs), logs[:20]
    assert any("was read while the Prefect server started" in line for line in logs), logs[:20]
    assert outcome.exit_code == EXIT_OK, outcome.message
    results = tmp_path / "reports" / truth["dataset_id"]
    assert outcome.results_dir == results

    for name, columns in REQUIRED_COLUMNS.items():
        table = pl.read_csv(results / name)
        assert set(columns.split(", ")) <= set(table.columns), name
        assert table.height > 0, name
    for name in ("calibration.parquet", "report.html", "report.pdf", "run.json"):
        assert (results / name).stat().st_size > 0, name

    calibration = pl.read_csv(results / "calibration.csv")
    assert set(calibration["method"]) == set(METHODS)
    assert set(calibration["frame"]) == {"cpcs", "wcs"}
    check_recovery(calibration, truth, "cpcs", ATOL_ORIGIN_UM, ATOL_DIRECTION_DEG)
    check_recovery(calibration, truth, "wcs", ATOL_ORIGIN_UM, ATOL_DIRECTION_DEG)

    monitoring = pl.read_csv(results / "monitoring.csv")
    assert set(monitoring["method"]) == set(METHODS)  # a row per method, each against truth
    for row in monitoring.iter_rows(named=True):
        stage = truth["sensors"][row["sensor_id"]]["monitoring"]["stages"][row["stage"]]
        measured = np.array([row["dx_um"], row["dy_um"], row["dz_um"]])
        np.testing.assert_allclose(
            measured, stage["displacement_wcs_um"], atol=ATOL_DISPLACEMENT_UM
        )

    record = json.loads((results / "run.json").read_text())
    assert record["dataset"]["content_hash"] == outcome.content_hash
    assert record["settings"]["pivot_mm"] == [15.0, -60.0, 110.0]
    assert record["warnings"] == []
    assert {s["status"] for s in record["sensors"].values()} == {"ok"}
    assert set(record["timings_s"]) >= {"ingest", "validate", "calibrate", "register", "accuracy"}


def test_noise_only_twin_errors_stay_within_the_predicted_uncertainty(tmp_path: Path) -> None:
    folder, truth = make_twin(tmp_path, "noise-only", seed=5)
    outcome = run_dataset(folder, tmp_path / "reports")
    assert outcome.exit_code == EXIT_OK, outcome.message
    results = tmp_path / "reports" / truth["dataset_id"]
    calibration = pl.read_csv(results / "calibration.csv")
    sd = pl.read_csv(results / "details" / "uncertainty.csv")
    rows = calibration.filter(pl.col("frame") == "cpcs").join(
        sd, on=["sensor_id", "repeat", "method"]
    )
    assert rows.height == calibration.filter(pl.col("frame") == "cpcs").height > 0
    for row in rows.iter_rows(named=True):
        sensor = truth["sensors"][row["sensor_id"]]
        origin = np.array([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]])
        sigma_um = np.array([row["sd_o_x_um"], row["sd_o_y_um"], row["sd_o_z_um"]])
        error_um = np.abs(origin - np.array(sensor["origin_cpcs_mm"])) * 1e3
        assert np.all(error_um < K_SIGMA * sigma_um), (row["sensor_id"], error_um, sigma_um)
        direction = np.array([row["t_x"], row["t_y"], row["t_z"]])
        assert angle_deg(direction, np.array(sensor["direction_cpcs"])) < K_SIGMA * row["sd_t_deg"]

    # WCS adds the registration: a point inside the datum-hole pattern is moved by less than the
    # tracker's per-hole noise, which the registration's residual RMS measures; 3 × RMS bounds it.
    record = json.loads((results / "run.json").read_text())
    wcs = calibration.filter(pl.col("frame") == "wcs").join(
        sd, on=["sensor_id", "repeat", "method"]
    )
    for row in wcs.iter_rows(named=True):
        sensor = truth["sensors"][row["sensor_id"]]
        origin = np.array([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]])
        sigma_um = np.array([row["sd_o_x_um"], row["sd_o_y_um"], row["sd_o_z_um"]])
        bound_um = (
            K_SIGMA * np.linalg.norm(sigma_um)
            + 3 * record["sensors"][row["sensor_id"]]["registration_rms_um"]
        )
        error_um = np.linalg.norm(origin - np.array(sensor["origin_wcs_mm"])) * 1e3
        assert error_um < bound_um, (row["sensor_id"], error_um, bound_um)


def test_rerun_replaces_the_results_atomically_with_identical_numbers(tmp_path: Path) -> None:
    folder, truth = make_twin(tmp_path, "noise-only", seed=9, repeats=1)
    first = run_dataset(folder, tmp_path / "reports")
    before = pl.read_csv(tmp_path / "reports" / truth["dataset_id"] / "calibration.csv")
    second = run_dataset(folder, tmp_path / "reports")
    after = pl.read_csv(tmp_path / "reports" / truth["dataset_id"] / "calibration.csv")
    assert first.content_hash == second.content_hash
    assert before.equals(after)
    leftovers = [p.name for p in (tmp_path / "reports").iterdir() if p.name != truth["dataset_id"]]
    assert leftovers == []
