"""Reading the positioners' inputs (docs/dataset.md): positioners.csv, the target and thermal
columns of sensors.csv, monitoring/temperatures.csv."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.iotools import read_dataset
from pipelines.simulation import SCENARIOS, simulate, write_dataset
from pipelines.simulation.positioners import POSITIONERS


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sim = simulate(SCENARIOS["positioners"], 5)
    return write_dataset(sim, tmp_path_factory.mktemp("inputs") / "positioners")


def test_the_inputs_are_read(folder: Path) -> None:
    dataset = read_dataset(folder)
    assert sorted(dataset.positioners) == sorted(POSITIONERS)
    np.testing.assert_allclose(dataset.positioners["HP"], POSITIONERS["HP"][1])
    assert dataset.temperatures is not None
    assert sorted(dataset.temperatures["probe_id"].unique()) == ["T.AP", "T.HP", "T.SP"]
    spec = dataset.sensors["AP.2"]
    assert spec.temp_probe == "T.AP" and spec.lever_mm == 80.0 and spec.cte_per_k == 23e-6
    assert spec.target_normal is not None
    assert float(np.linalg.norm(spec.target_normal)) == pytest.approx(1.0)
    assert spec.target_u_rad == pytest.approx(1e-3)


def test_a_probe_without_its_bracket_is_quarantined(folder: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    sensors = pl.read_csv(copy / "sensors.csv")
    sensors = sensors.with_columns(
        pl.when(pl.col("sensor_id") == "SP.x")
        .then(None)
        .otherwise(pl.col("lever_mm"))
        .alias("lever_mm")
    )
    sensors.write_csv(copy / "sensors.csv")
    dataset = read_dataset(copy)
    assert "SP.x" not in dataset.sensors
    assert "temp_probe without cte_per_k and lever_mm" in dataset.invalid_sensors["SP.x"]


def test_temperatures_of_another_time_type_are_not_used(folder: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    temperatures = pl.read_csv(copy / "monitoring" / "temperatures.csv")
    temperatures = temperatures.with_columns(pl.lit("2026-01-01T00:00:00Z").alias("time"))
    temperatures.head(1).write_csv(copy / "monitoring" / "temperatures.csv")
    dataset = read_dataset(copy)
    assert dataset.temperatures is None
    assert any(
        "monitoring/temperatures.csv uses iso time but the monitoring stream uses seconds: "
        "temperatures not used" in w
        for w in dataset.warnings
    )
