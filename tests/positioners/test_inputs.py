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


def write_temperatures_tdms(
    path: Path, frame: pl.DataFrame, *, group: str = "temperatures", time_channel: str = ""
) -> None:
    """temperatures.csv as TDMS written by npTDMS: one channel per probe in two segments (two
    data chunks), waveform timing, or a shared time channel when ``time_channel`` is named."""
    from nptdms import ChannelObject, TdmsWriter

    parts = {str(k[0]): p.sort("time") for k, p in frame.group_by("probe_id", maintain_order=True)}
    n = min(p.height for p in parts.values())
    half = n // 2
    with TdmsWriter(path) as writer:
        for lo, hi in ((0, half), (half, n)):
            objects = []
            for probe, part in parts.items():
                time = part["time"].to_numpy()
                properties = {"wf_start_offset": float(time[0]), "wf_increment": 5.0}
                objects.append(
                    ChannelObject(
                        group, probe, part["temp_c"].to_numpy()[lo:hi], properties=properties
                    )
                )
            if time_channel:
                first = next(iter(parts.values()))
                objects.append(ChannelObject(group, time_channel, first["time"].to_numpy()[lo:hi]))
            writer.write_segment(objects)


@pytest.mark.parametrize("time_channel", ["", "t"])
def test_temperatures_are_read_from_tdms_as_from_csv(
    folder: Path, tmp_path: Path, time_channel: str
) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    csv = copy / "monitoring" / "temperatures.csv"
    frame = pl.read_csv(csv)
    assert (
        frame.group_by("probe_id")
        .agg(pl.col("time").diff().drop_nulls().unique())["time"]
        .to_list()
        == [[5.0]] * 3
    )  # the twin samples every 5 s: waveform timing holds
    write_temperatures_tdms(
        copy / "monitoring" / "temperatures.tdms", frame, time_channel=time_channel
    )
    if time_channel:
        with (copy / "dataset.toml").open("a", encoding="utf-8") as handle:
            handle.write(f'\n[monitoring.tdms]\ntime_channel = "{time_channel}"\n')
    shadowed = read_dataset(copy)  # the CSV beside it wins, and says so
    assert (
        "monitoring/temperatures.tdms ignored: monitoring/temperatures.csv beside it wins"
        in shadowed.warnings
    )
    expected = read_dataset(copy).temperatures
    csv.unlink()
    dataset = read_dataset(copy)
    assert dataset.temperatures is not None and expected is not None
    assert dataset.monitoring_stream is not None  # the .tdms is not taken for a stream part
    columns = ["probe_id", "time_s", "temp_c"]
    assert dataset.temperatures.select(columns).equals(expected.select(columns))
    assert "monitoring/temperatures.tdms" in dataset.files


def test_temperatures_tdms_without_its_group_names_the_groups(folder: Path, tmp_path: Path) -> None:
    import shutil

    from pipelines.errors import InputError

    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    csv = copy / "monitoring" / "temperatures.csv"
    write_temperatures_tdms(
        copy / "monitoring" / "temperatures.tdms", pl.read_csv(csv), group="daq"
    )
    csv.unlink()
    with pytest.raises(
        InputError,
        match=r"monitoring/temperatures.tdms.*no group 'temperatures' \(the file has: daq\)",
    ):
        read_dataset(copy)
