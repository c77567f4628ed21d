"""DAQ adapters at their API boundary (TDMS file, a fake NI-DAQmx task) and the journal."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import polars as pl
import pytest
from nptdms import ChannelObject, TdmsWriter

from pipelines.acquisition.daq import NiDaq, TdmsDaq, open_daq
from pipelines.acquisition.gcs_server import TwinController
from pipelines.acquisition.hexapod import AcquisitionError
from pipelines.acquisition.journal import Journal
from pipelines.cli import main


class FakeTask:
    """The nidaqmx.Task methods NiDaq calls, recording how it was set up."""

    made: ClassVar[list[FakeTask]] = []

    def __init__(self) -> None:
        self.channels: list[str] = []
        self.timing_calls: list[tuple[float, int]] = []
        self.closed = False
        self.ai_channels = self
        self.timing = self
        FakeTask.made.append(self)

    def add_ai_voltage_chan(self, name: str) -> None:
        self.channels.append(name)

    def cfg_samp_clk_timing(self, rate: float, samps_per_chan: int) -> None:
        self.timing_calls.append((rate, samps_per_chan))

    def read(self, number_of_samples_per_channel: int) -> list[float]:
        return list(np.linspace(1.0, 3.0, number_of_samples_per_channel))  # mean 2 V

    def close(self) -> None:
        self.closed = True


def test_nidaqmx_adapter_scales_the_mean_voltage() -> None:
    FakeTask.made.clear()
    daq = open_daq(
        "nidaqmx:Dev1/ai0,Dev1/ai1;mm_per_volt=0.5;offset_mm=0.25;samples=11", "h", FakeTask
    )
    assert isinstance(daq, NiDaq)
    assert daq.read_mm("S2", 2, 0) == pytest.approx(0.25 + 0.5 * 2.0, abs=1e-12)
    (task,) = FakeTask.made
    assert task.channels == ["Dev1/ai1"] and task.timing_calls == [(1000.0, 11)]
    with pytest.raises(AcquisitionError, match="lists 2 channels, sensor 3 asked"):
        daq.read_mm("S3", 3, 0)
    daq.close()
    assert task.closed


def test_nidaqmx_without_the_driver_says_what_to_install() -> None:
    daq = open_daq("nidaqmx:Dev1/ai0", "h")
    with pytest.raises(AcquisitionError, match="needs the nidaqmx package"):
        daq.read_mm("S1", 1, 0)


def test_bad_daq_specs_are_refused() -> None:
    with pytest.raises(AcquisitionError, match="--daq must be twin"):
        open_daq("serial:COM1", "h")
    with pytest.raises(AcquisitionError, match="unknown option 'gain'"):
        open_daq("nidaqmx:Dev1/ai0;gain=2", "h")


def test_a_tdms_recording_is_replayed_into_the_dataset(
    plan_dir: Path, controller: TwinController, argv: Callable[..., list[str]], tmp_path: Path
) -> None:
    plan = pl.read_csv(plan_dir / "poses.csv")
    recording = tmp_path / "readings.tdms"
    with TdmsWriter(recording) as writer:
        channels = [
            ChannelObject(
                "readings", str(sid), group.sort("repeat", "sample")["expected_delta_mm"].to_numpy()
            )
            for (sid,), group in plan.group_by(["sensor_id"])
        ]
        writer.write_segment(channels)
    out = tmp_path / "out"
    args = argv(plan_dir, controller.port, out)
    args[args.index("twin")] = f"tdms:{recording}"
    assert main(args) == 0
    got = pl.read_csv(out / "calibration/poses.csv").join(
        plan, on=["sensor_id", "repeat", "sample"]
    )
    np.testing.assert_allclose(got["delta_mm"], got["expected_delta_mm"], atol=1e-12)
    with pytest.raises(AcquisitionError, match="no channel 'XX'"):
        TdmsDaq(recording).read_mm("XX", 1, 0)


def test_the_journal_cuts_a_torn_last_line(tmp_path: Path) -> None:
    path = tmp_path / "acquisition" / "journal.jsonl"
    journal = Journal.open(path)
    record: dict[str, Any] = {"event": "pose", "sensor_id": "S1", "repeat": 0, "sample": 3}
    journal.append(record)
    with path.open("a") as handle:
        handle.write('{"event": "pose", "sensor_id": "S1", "rep')  # killed mid-write
    again = Journal.open(path)
    assert again.done() == {("S1", 0, 3)}
    assert path.read_text().endswith("}\n")
    path.write_text("not json\n")
    with pytest.raises(AcquisitionError, match="line 1 is not JSON"):
        Journal.open(path)
