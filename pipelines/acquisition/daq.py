"""DAQ adapters behind one small Protocol: the twin, a TDMS recording, NI-DAQmx.

``--daq SPEC`` of ``microdisp acquire``:

- ``twin`` (or ``twin:HOST:PORT``): the twin controller's simulated sensors, read as its analog
  inputs (``TAV? n``, n = the sensor's row in sensors.csv, from 1) over a second PIPython link
  (to the ``--hexapod`` controller unless HOST:PORT is given).
- ``tdms:PATH``: a TDMS recording (npTDMS): group ``readings``, one channel per sensor id, the
  readings [mm] in the plan's acquisition order of that sensor (repeat-major, then sample).
- ``nidaqmx:CHANNELS[;mm_per_volt=F][;offset_mm=F][;samples=N][;rate_hz=F]``: NI-DAQmx through
  the ``nidaqmx`` package (NI's driver needed): CHANNELS is one physical channel per sensor in
  sensors.csv order, comma-separated (``Dev1/ai0,Dev1/ai1``); each reading is the mean of N
  samples at rate_hz, δ = offset_mm + mm_per_volt · V (the conditioner's linear output).

Every adapter answers ``read_mm(sensor_id, channel, pose_index)``: the reading of one sensor at
the current pose (pose_index: its place in that sensor's acquisition order, for recordings).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pipelines.acquisition.hexapod import AcquisitionError, parse_host

TDMS_GROUP = "readings"
DEFAULT_SAMPLES = 100
DEFAULT_RATE_HZ = 1000.0


class Daq(Protocol):
    """A DAQ: one reading of one sensor at the current pose [mm]."""

    def read_mm(self, sensor_id: str, channel: int, pose_index: int) -> float: ...
    def close(self) -> None: ...


@dataclass
class TwinDaq:
    """The twin controller's sensors as analog inputs (``TAV?``), through PIPython."""

    host: str
    port: int

    def __post_init__(self) -> None:
        from pipelines.acquisition.hexapod import PIHexapod

        self._link = PIHexapod(self.host, self.port).connect()

    def read_mm(self, sensor_id: str, channel: int, pose_index: int) -> float:
        answer = self._link._call("qTAV", [channel])
        return float(answer[channel])

    def close(self) -> None:
        self._link.close()


@dataclass
class TdmsDaq:
    """A TDMS recording replayed pose by pose (module docstring)."""

    path: Path

    def __post_init__(self) -> None:
        from nptdms import TdmsFile

        if not self.path.is_file():
            raise AcquisitionError(f"TDMS recording {self.path} does not exist")
        tdms = TdmsFile.read(self.path)
        names = [g.name for g in tdms.groups()]
        if TDMS_GROUP not in names:
            raise AcquisitionError(
                f"TDMS recording {self.path} has no group {TDMS_GROUP!r} (groups: {names})"
            )
        group = tdms[TDMS_GROUP]
        self._channels = {c.name: np.asarray(c[:], dtype=np.float64) for c in group.channels()}

    def read_mm(self, sensor_id: str, channel: int, pose_index: int) -> float:
        values = self._channels.get(sensor_id)
        if values is None:
            raise AcquisitionError(
                f"TDMS recording {self.path}: no channel {sensor_id!r} in group {TDMS_GROUP!r}"
            )
        if pose_index >= values.size:
            raise AcquisitionError(
                f"TDMS recording {self.path}: channel {sensor_id!r} has {values.size} readings, "
                f"pose {pose_index} asked"
            )
        return float(values[pose_index])

    def close(self) -> None:
        return None


@dataclass
class NiDaq:
    """NI-DAQmx through ``nidaqmx`` (module docstring).

    ``task_factory`` makes the task (``nidaqmx.Task`` by default); a test passes an object with
    the same methods: ``ai_channels.add_ai_voltage_chan(name)``,
    ``timing.cfg_samp_clk_timing(rate, samps_per_chan=n)``,
    ``read(number_of_samples_per_channel=n)``, ``close()``.
    """

    channels: tuple[str, ...]
    mm_per_volt: float = 1.0
    offset_mm: float = 0.0
    samples: int = DEFAULT_SAMPLES
    rate_hz: float = DEFAULT_RATE_HZ
    task_factory: Callable[[], Any] | None = None
    _tasks: dict[int, Any] = field(default_factory=dict, init=False)

    def _factory(self) -> Callable[[], Any]:
        if self.task_factory is not None:
            return self.task_factory
        try:
            import nidaqmx  # type: ignore[import-not-found, unused-ignore]
        except ImportError as error:
            raise AcquisitionError(
                "--daq nidaqmx needs the nidaqmx package and NI's DAQmx driver "
                "(pip install nidaqmx; NI-DAQmx from ni.com)"
            ) from error
        factory: Callable[[], Any] = nidaqmx.Task
        return factory

    def _task(self, channel: int) -> Any:
        if channel not in self._tasks:
            if not 1 <= channel <= len(self.channels):
                raise AcquisitionError(
                    f"--daq nidaqmx lists {len(self.channels)} channels, sensor {channel} asked"
                )
            task = self._factory()()
            task.ai_channels.add_ai_voltage_chan(self.channels[channel - 1])
            task.timing.cfg_samp_clk_timing(self.rate_hz, samps_per_chan=self.samples)
            self._tasks[channel] = task
        return self._tasks[channel]

    def read_mm(self, sensor_id: str, channel: int, pose_index: int) -> float:
        volts = np.asarray(
            self._task(channel).read(number_of_samples_per_channel=self.samples),
            dtype=np.float64,
        )
        if volts.size == 0 or not np.all(np.isfinite(volts)):
            raise AcquisitionError(
                f"NI-DAQmx channel {self.channels[channel - 1]} gave no finite samples"
            )
        return float(self.offset_mm + self.mm_per_volt * volts.mean())

    def close(self) -> None:
        for task in self._tasks.values():
            with contextlib.suppress(Exception):
                task.close()
        self._tasks.clear()


def _options(parts: list[str], spec: str) -> dict[str, float]:
    options: dict[str, float] = {}
    for part in parts:
        key, _, value = part.partition("=")
        if key not in ("mm_per_volt", "offset_mm", "samples", "rate_hz"):
            raise AcquisitionError(f"--daq {spec!r}: unknown option {key!r}")
        try:
            options[key] = float(value)
        except ValueError:
            raise AcquisitionError(
                f"--daq {spec!r}: {key} must be a number, got {value!r}"
            ) from None
    return options


def open_daq(spec: str, hexapod: str, task_factory: Callable[[], Any] | None = None) -> Daq:
    """The DAQ adapter of a ``--daq SPEC`` (module docstring)."""
    kind, _, rest = spec.partition(":")
    if kind == "twin":
        host, port = parse_host(rest or hexapod)
        return TwinDaq(host, port)
    if kind == "tdms" and rest:
        return TdmsDaq(Path(rest))
    if kind == "nidaqmx" and rest:
        channels, *parts = rest.split(";")
        options = _options(parts, spec)
        return NiDaq(
            tuple(c.strip() for c in channels.split(",") if c.strip()),
            mm_per_volt=options.get("mm_per_volt", 1.0),
            offset_mm=options.get("offset_mm", 0.0),
            samples=int(options.get("samples", DEFAULT_SAMPLES)),
            rate_hz=options.get("rate_hz", DEFAULT_RATE_HZ),
            task_factory=task_factory,
        )
    raise AcquisitionError(
        f"--daq must be twin[:HOST:PORT], tdms:PATH or nidaqmx:CHANNELS[;options], got {spec!r}"
    )
